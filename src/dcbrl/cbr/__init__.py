"""Case-based reasoning over array case bases, one module per phase (after cbrkit's layout).

`case_base` (the stores: CB, TCB, TCB_others), `retrieve`, `reuse`, `revise`, `retain` (adoption
and removal), `share` (received cases into TCB_others), and `cycle` (SPEC 4 steps 5-8 composed
at an episode's end). Every rule works on one agent's or one world's arrays inside the kernels.

Only the constant below lives here, so that the parameters' module (`dcbrl.learners.params`)
can name its default without importing the kernels.
"""

#: tv of a new case, and of a received one when merged [paper: tv = 0.5]; the default of `tv0`.
INITIAL_TRUST = 0.5
