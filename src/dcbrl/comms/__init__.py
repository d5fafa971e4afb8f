"""The agents' channel (`channel`: delay, loss, range, cost) and its message kinds (`messages`)."""
