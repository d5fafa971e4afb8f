"""dcbrl's learners in other environments: the PettingZoo driver (`driver`: train, evaluate and
play a team on any ``ParallelEnv``), the adapters of other multi-agent APIs (`adapters`) and the
tile coding of Box observations (`wrappers`). A layer above the learners and the environments,
below the experiments."""
