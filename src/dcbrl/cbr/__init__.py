"""Case-based reasoning over array case bases, one module per phase (after cbrkit's layout).

`case_base` (the stores: CB, TCB, TCB_others), `retrieve`, `reuse`, `revise`, `retain` (adoption
and removal), `share` (received cases into TCB_others), and `cycle` (SPEC 4 steps 5-8 composed
at an episode's end). Every rule works on one agent's or one world's arrays inside the kernels.
"""
