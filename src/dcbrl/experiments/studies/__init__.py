"""Ready-made studies beyond the paper, one module each (see docs/studies.md).

- `channel`: the four algorithms under channel delay x drop (one experiment).
- `team_size`: success and cost against the number of agents (one experiment per N).
- `common`: what every study shares: its typed outcome, `study.json`, Markdown and figure helpers.

Each study is one or more ordinary experiments run by `runner.run_experiment` (plan -> backend ->
store -> report), so it uses every backend, resumes, and leaves a normal results folder per
experiment; its own figure, ``study.md`` and ``study.json`` are then made from the stores.
"""
