"""Write tests/data/team_v2_dcbrl.npz with the version-2 writer (main at 0422223)."""
import sys

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from dcbrl.learners.io import FORMAT_VERSION, save_team

assert FORMAT_VERSION == 2
sc = load_scenario("paper")
p = make_params("dcbrl")
res = train(sc, "dcbrl", p, [21], episodes=300)
print(res.learner.case_base_size())
save_team(sys.argv[1], res.learner, "dcbrl", p, sc, seed=21, episodes_trained=300)
