"""Team files: a round trip keeps every array and the meta; bad files fail with TeamFileError."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dcbrl.envs.scenario import Scenario, load_scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.integration.driver import acting_copy
from dcbrl.learners import make_params
from dcbrl.learners.io import (
    FORMAT_VERSION,
    TeamFileError,
    load_team,
    observation_meta,
    package_version,
    save_team,
)

ALGORITHMS = ["dcbrl", "ma-ql", "ma-lql", "ma-hql"]
SEEDS = [11, 12]
EPISODES = 60


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario("paper")


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory, paper: Scenario) -> dict[str, Any]:
    """Each algorithm trained briefly on the paper preset (2 worlds), world 1 saved."""
    folder = tmp_path_factory.mktemp("teams")
    out = {}
    for algorithm in ALGORITHMS:
        params = make_params(algorithm)
        result = train(paper, algorithm, params, SEEDS, episodes=EPISODES)
        path = save_team(folder / f"{algorithm}.npz", result.learner, algorithm, params, paper,
                         world=1, seed=SEEDS[1], episodes_trained=EPISODES)
        out[algorithm] = (path, result.learner, params)
    return out


def entries(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def rewrite(src: Path, dst: Path, **changes: Any) -> Path:
    """A copy of a team file with entries replaced (None removes one) or meta fields changed."""
    e = entries(src)
    meta = json.loads(e["meta"].tobytes())
    for key, value in changes.items():
        if key.startswith("meta_") and value is None:
            del meta[key.removeprefix("meta_")]
        elif key.startswith("meta_"):
            meta[key.removeprefix("meta_")] = value
        elif value is None:
            del e[key]
        else:
            e[key] = value
    e["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    with open(dst, "wb") as f:
        np.savez_compressed(f, allow_pickle=False, **e)
    return dst


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_round_trip_keeps_arrays_and_meta(algorithm: str, saved: dict[str, Any],
                                          paper: Scenario) -> None:
    path, learner, params = saved[algorithm]
    assert path.suffix == ".npz" and path.is_file()
    team = load_team(path)
    assert team.algorithm == algorithm and team.params == params
    assert team.scenario == paper
    assert Scenario.model_validate(team.meta["scenario"]) == paper
    assert team.meta["format"] == "dcbrl-team" and team.meta["format_version"] == FORMAT_VERSION
    assert team.meta["seed"] == SEEDS[1] and team.meta["episodes_trained"] == EPISODES
    assert team.meta["package_version"] == package_version()
    original, loaded = learner.state(), team.learner.state()
    assert set(loaded) == set(original)
    assert set(entries(path)) == set(original) | {"meta"}
    for name, arr in original.items():
        assert loaded[name].shape == (1, *arr.shape[1:])
        np.testing.assert_array_equal(loaded[name][0], arr[1])  # world 1, not world 0
        assert loaded[name].dtype == arr.dtype
    assert not np.array_equal(original["q"][0], original["q"][1])  # the worlds do differ
    if algorithm == "dcbrl":
        assert loaded["cb_present"].any()
        assert team.learner.case_base_size()[0] == learner.case_base_size()[1]


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_loaded_team_acts_like_the_original(algorithm: str, saved: dict[str, Any],
                                            paper: Scenario) -> None:
    path, learner, _ = saved[algorithm]
    team = load_team(path)
    cells = np.arange(paper.n_observations)
    # greedy actions depend on each agent's own observation: cover every observation of each
    pairs = np.concatenate([np.stack([cells, cells], 1), np.stack([cells, cells[::-1]], 1)])
    # the greedy policy of each, its tie draws the same stream for the loaded team's world 0
    # and the original's world 1
    loaded = acting_copy(team.learner, True, [np.random.default_rng(3)])
    orig = acting_copy(learner, True, [np.random.default_rng(9), np.random.default_rng(3)])
    for pair in pairs:
        a_loaded = loaded.act(pair[None], np.ones((1, 2), bool))
        a_orig = orig.act(np.stack([pair, pair]), np.ones((2, 2), bool))[1]  # world 1 of 2
        np.testing.assert_array_equal(a_loaded[0], a_orig)


def test_save_writes_exactly_the_given_name(tmp_path: Path, saved: dict[str, Any],
                                            paper: Scenario) -> None:
    _, learner, params = saved["ma-ql"]
    path = save_team(tmp_path / "team.bin", learner, "ma-ql", params, paper)
    assert path == tmp_path / "team.bin" and path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["team.bin"]  # no temp file left
    assert load_team(path).meta["seed"] is None
    with pytest.raises(IndexError, match="world 2 out of range"):
        save_team(tmp_path / "x.npz", learner, "ma-ql", params, paper, world=2)


def test_random_bytes_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "random.npz"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(TeamFileError, match="not a team file: a team file is an .npz"):
        load_team(bad)


def test_truncated_file_is_refused(tmp_path: Path, saved: dict[str, Any]) -> None:
    data = saved["dcbrl"][0].read_bytes()
    cut = tmp_path / "half.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TeamFileError, match="corrupt or truncated"):
        load_team(cut)


def test_foreign_npz_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.zeros(3), bias=np.ones(2))
    with pytest.raises(TeamFileError, match=r"no 'meta' entry \(keys: bias, weights\)"):
        load_team(other)
    npy = tmp_path / "plain.npy"
    np.save(npy, np.arange(4))
    with pytest.raises(TeamFileError, match="single .npy array"):
        load_team(npy)
    with pytest.raises(TeamFileError, match="no such team file"):
        load_team(tmp_path / "missing.npz")


def test_wrong_format_or_version_is_refused(tmp_path: Path, saved: dict[str, Any]) -> None:
    src = saved["ma-ql"][0]
    newer = FORMAT_VERSION + 1
    with pytest.raises(TeamFileError, match=f"format version {newer} is not supported"):
        load_team(rewrite(src, tmp_path / "v3.npz", meta_format_version=FORMAT_VERSION + 1))
    with pytest.raises(TeamFileError, match="meta format is 'something-else'"):
        load_team(rewrite(src, tmp_path / "fmt.npz", meta_format="something-else"))
    with pytest.raises(TeamFileError, match="unknown algorithm 'ppo'"):
        load_team(rewrite(src, tmp_path / "alg.npz", meta_algorithm="ppo"))
    with pytest.raises(TeamFileError, match="invalid ma-ql parameters in meta: alpha"):
        load_team(rewrite(src, tmp_path / "par.npz", meta_params={"alpha": 7}))
    with pytest.raises(TeamFileError, match="seed must be a non-negative integer"):
        load_team(rewrite(src, tmp_path / "seed.npz", meta_seed="eleven"))
    bad_json = tmp_path / "json.npz"
    e = entries(src)
    e["meta"] = np.frombuffer(b"{not json", dtype=np.uint8)
    np.savez(bad_json, allow_pickle=False, **e)
    with pytest.raises(TeamFileError, match="'meta' is not UTF-8 JSON"):
        load_team(bad_json)


def test_arrays_that_do_not_fit_the_scenario_are_refused(
    tmp_path: Path, saved: dict[str, Any], paper: Scenario
) -> None:
    src = saved["dcbrl"][0]
    bigger = paper.model_dump(mode="json") | {"width": 6}
    with pytest.raises(TeamFileError, match=r"'q' has shape \(2, 25, 4\).*give \(2, 30, 4\)"):
        load_team(rewrite(src, tmp_path / "wide.npz", meta_scenario=bigger,
                          meta_observation=observation_meta(parse_scenario(bigger))))
    with pytest.raises(TeamFileError, match="n_observations.: 25.*does not match.*30"):
        load_team(rewrite(src, tmp_path / "wide2.npz", meta_scenario=bigger))
    with pytest.raises(TeamFileError, match="invalid scenario"):
        load_team(rewrite(src, tmp_path / "sc.npz", meta_scenario={"width": 5}))
    with pytest.raises(TeamFileError, match="do not match"):
        load_team(rewrite(src, tmp_path / "nocb.npz", cb_tv=None))
    with pytest.raises(TeamFileError, match="'cb_er' has dtype float32"):
        load_team(rewrite(src, tmp_path / "f32.npz",
                          cb_er=entries(src)["cb_er"].astype(np.float32)))
    actions = entries(src)["cb_action"].copy()
    present = entries(src)["cb_present"]
    actions[present] = 9
    with pytest.raises(TeamFileError, match="outside 0..3"):
        load_team(rewrite(src, tmp_path / "act.npz", cb_action=actions))
    q = entries(src)["q"].copy()
    q[0, 0, 0] = np.nan
    with pytest.raises(TeamFileError, match="non-finite"):
        load_team(rewrite(src, tmp_path / "nan.npz", q=q))
    with pytest.raises(TeamFileError, match="'q' has shape"):
        load_team(rewrite(saved["ma-lql"][0], tmp_path / "q1.npz", q=q[:1]))


def test_hostile_files_are_named(tmp_path: Path, saved: dict[str, Any], paper: Scenario) -> None:
    """A text file, a directory, deeply nested meta JSON, a meta beyond the limits, and an
    array larger than its scenario allows are each refused with a message naming the problem."""
    text = tmp_path / "notes.npz"
    text.write_text("hello, not a team\n")
    with pytest.raises(TeamFileError, match="not a team file.*starts with b'hell'"):
        load_team(text)
    with pytest.raises(TeamFileError, match="a directory, not a team file"):
        load_team(tmp_path)
    src = saved["ma-ql"][0]
    e = entries(src)
    e["meta"] = np.frombuffer(b"[" * 100_000 + b"]" * 100_000, dtype=np.uint8)
    deep = tmp_path / "deep.npz"
    np.savez(deep, allow_pickle=False, **e)
    with pytest.raises(TeamFileError, match="nested too deeply"):
        load_team(deep)
    sc = paper.model_dump(mode="json")
    for change, words in [({"width": 10**12}, "width"), ({"max_steps": 10**30}, "max_steps")]:
        with pytest.raises(TeamFileError, match=words):
            load_team(rewrite(src, tmp_path / "big.npz", meta_scenario=sc | change))
    many = sc | {"width": 64, "height": 64, "agents": [
        {"start": [r, c], "target": [63, 63]} for r in range(2) for c in range(33)][:65]}
    with pytest.raises(TeamFileError, match="at most 64"):
        load_team(rewrite(src, tmp_path / "65.npz", meta_scenario=many))
    q = np.zeros((2, 25, 400))  # 100 times the bytes of the (2, 25, 4) table
    with pytest.raises(TeamFileError, match="'q' holds .* bytes, more than"):
        load_team(rewrite(src, tmp_path / "huge.npz", q=q))


def test_parameters_doc_is_generated() -> None:
    """docs/parameters.md is `dcbrl params --markdown`'s output (the single source is params.py)."""
    from dcbrl.learners.params import parameters_markdown

    doc = Path(__file__).parents[2] / "docs" / "parameters.md"
    assert doc.read_text(encoding="utf-8") == parameters_markdown() + "\n"


# ---- format version 2: the observation kind and the feature layout -------------------------------
def test_meta_records_the_observation(saved: dict[str, Any], paper: Scenario) -> None:
    meta = load_team(saved["dcbrl"][0]).meta
    assert meta["format_version"] == FORMAT_VERSION == 5
    assert meta["observation"] == {"kind": "cell", "n_observations": 25, "features": None}


#: A DCBRL team (paper preset, seed 21, 300 episodes) written by the version-2 writer at 0422223
#: (`tests/data/make_team_v2.py`).
V2_FILE = Path(__file__).parents[1] / "data" / "team_v2_dcbrl.npz"


def test_version_2_file_still_loads() -> None:
    """The version-2 file loads with its arrays (int64 case actions), and the team's sender
    reputation, which version 2 did not save, is fresh."""
    written = entries(V2_FILE)
    assert json.loads(written["meta"].tobytes())["format_version"] == 2
    assert written["cb_action"].dtype == np.int64 and "trust_up" not in written
    team = load_team(V2_FILE)
    state = team.learner.state()
    for name in ("q", "cb_present", "cb_action", "cb_tv", "cb_er"):
        np.testing.assert_array_equal(state[name][0], written[name])
    assert written["cb_present"].sum() > 0
    assert not state["trust_up"].any() and not state["trust_down"].any()
    assert (state["trust_origin"] == -1).all()


def test_version_1_file_still_loads(tmp_path: Path) -> None:
    """A file as version 1 wrote it (no `observation` in meta) loads with the same arrays."""
    old = rewrite(V2_FILE, tmp_path / "v1.npz", meta_format_version=1, meta_observation=None)
    assert "observation" not in json.loads(entries(old)["meta"].tobytes())
    team = load_team(old)
    assert team.meta["format_version"] == 1
    for name, array in load_team(V2_FILE).learner.state().items():
        np.testing.assert_array_equal(team.learner.state()[name], array)


def test_version_3_saves_int8_case_actions_and_the_reputation(
    tmp_path: Path, saved: dict[str, Any]
) -> None:
    path, learner, _ = saved["dcbrl"]
    written = entries(path)
    assert written["cb_action"].dtype == np.int8
    assert {"trust_up", "trust_down", "trust_origin"} <= set(written)
    assert load_team(path).learner.state()["cb_action"].dtype == np.int64
    up = learner.state()["trust_up"]
    up[1, 0, 1] = 3.0  # a reputation as training leaves it: carried by the file
    again = save_team(tmp_path / "t.npz", learner, "dcbrl", saved["dcbrl"][2], load_scenario(
        "paper"), world=1, seed=SEEDS[1])
    assert load_team(again).learner.state()["trust_up"][0, 0, 1] == 3.0
    with pytest.raises(TeamFileError, match="'cb_action' has dtype int64, expected int8"):
        load_team(rewrite(path, tmp_path / "i64.npz",
                          cb_action=written["cb_action"].astype(np.int64)))
    origin = written["trust_origin"].copy()
    origin[0, 0] = 7
    with pytest.raises(TeamFileError, match="'trust_origin' names agents outside -1..1"):
        load_team(rewrite(path, tmp_path / "origin.npz", trust_origin=origin))


def test_version_5_saves_the_finders_and_the_first_hand_reputation(
    tmp_path: Path, saved: dict[str, Any]
) -> None:
    """DCBRL's case finders and first-hand reputation (SPEC 6.4, the finder defences) are saved
    and loaded back; a version-4 file (without them) loads with each case's finder its sender
    and a fresh first-hand reputation; a finder outside the team is refused."""
    path, learner, params = saved["dcbrl"]
    state = learner.state()
    state["trust_first_down"][1, 0, 1] = 4.0
    state["trust_origin"][1, 0, 3] = 1
    state["trust_finder"][1, 0, 3] = 0  # agent 0's case, relayed back to it by agent 1
    again = save_team(tmp_path / "t.npz", learner, "dcbrl", params, load_scenario("paper"),
                      world=1, seed=SEEDS[1])
    loaded = load_team(again).learner.state()
    assert loaded["trust_first_down"][0, 0, 1] == 4.0 and loaded["trust_finder"][0, 0, 3] == 0
    np.testing.assert_array_equal(loaded["trust_finder"][0], state["trust_finder"][1])
    old = load_team(rewrite(again, tmp_path / "v4.npz", meta_format_version=4,
                            trust_finder=None, trust_first_up=None,
                            trust_first_down=None)).learner.state()
    np.testing.assert_array_equal(old["trust_finder"][0], state["trust_origin"][1])
    assert not old["trust_first_down"].any()
    finder = entries(again)["trust_finder"].copy()
    finder[0, 0] = 2
    with pytest.raises(TeamFileError, match="'trust_finder' names agents outside -1..1"):
        load_team(rewrite(again, tmp_path / "finder.npz", trust_finder=finder))


@pytest.mark.parametrize("algorithm", ["ma-ql", "ma-lql", "ma-hql"])
def test_version_4_saves_the_baselines_reputation(
    tmp_path: Path, saved: dict[str, Any], algorithm: str
) -> None:
    """A baseline's sender reputation of its Q-entries (SPEC 6.4) is saved and loaded back; a
    version-3 file of a baseline (without it) still loads, with a fresh reputation."""
    path, learner, params = saved[algorithm]
    assert {"trust_up", "trust_down"} <= set(entries(path))
    state = learner.state()
    state["trust_down"][1, 1, 0] = 9.0  # receiver 1 has caught sender 0 lying nine times
    again = save_team(tmp_path / "t.npz", learner, algorithm, params, load_scenario("paper"),
                      world=1, seed=SEEDS[1])
    loaded = load_team(again).learner.state()
    assert loaded["trust_down"][0, 1, 0] == 9.0
    np.testing.assert_array_equal(loaded["q"][0], state["q"][1])
    old = rewrite(again, tmp_path / "v3.npz", meta_format_version=3, trust_up=None,
                  trust_down=None)
    fresh = load_team(old).learner.state()
    assert not fresh["trust_down"].any() and not fresh["trust_up"].any()
    np.testing.assert_array_equal(fresh["q"][0], state["q"][1])
    with pytest.raises(TeamFileError, match="do not match"):  # version 4 must carry them
        load_team(rewrite(again, tmp_path / "v4.npz", trust_up=None))


def test_vector_case_base_round_trip(tmp_path: Path, paper: Scenario) -> None:
    """A DCBRL team with similarity retrieval on features (theta > 0): the vector CB and its
    exact-code index survive the file; a key whose code is wrong, or twice, is refused."""
    data = paper.model_dump(mode="json")
    data["options"] |= {"observation": "features"}
    sc = parse_scenario(data)
    params = make_params("dcbrl", {"theta": 0.2, "cb_capacity": 64})
    result = train(sc, "dcbrl", params, [5], episodes=150)
    assert result.learner.kernel_params.similar
    path = save_team(tmp_path / "v.npz", result.learner, "dcbrl", params, sc, seed=5)
    written = entries(path)
    assert "vcb_keys" in written and "cb_present" not in written
    assert written["vcb_action"].dtype == np.int8
    team = load_team(path)
    original, loaded = result.learner.state(), team.learner.state()
    for name, array in original.items():
        np.testing.assert_array_equal(loaded[name], array, err_msg=name)
    assert written["vcb_present"].sum() > 0
    np.testing.assert_array_equal(team.learner.team.vectors.slot_of,
                                  result.learner.team.vectors.slot_of)
    present = np.argwhere(written["vcb_present"])
    codes = written["vcb_code"].copy()
    n, c = present[0]
    codes[n, c] += 1
    with pytest.raises(TeamFileError, match="is not the exact code of its key"):
        load_team(rewrite(path, tmp_path / "code.npz", vcb_code=codes))
    if written["vcb_present"][n].sum() > 1:
        other = np.flatnonzero(written["vcb_present"][n])[1]
        twice = written["vcb_code"].copy()
        twice[n, other] = twice[n, c]
        with pytest.raises(TeamFileError, match="holds one key twice"):
            load_team(rewrite(path, tmp_path / "twice.npz", vcb_code=twice))


def test_version_2_needs_the_observation(tmp_path: Path, saved: dict[str, Any]) -> None:
    src = saved["ma-ql"][0]
    with pytest.raises(TeamFileError, match="meta lacks observation"):
        load_team(rewrite(src, tmp_path / "none.npz", meta_observation=None))
    wrong = {"kind": "features", "n_observations": 25, "features": None}
    with pytest.raises(TeamFileError, match="does not match its scenario"):
        load_team(rewrite(src, tmp_path / "wrong.npz", meta_observation=wrong))


@pytest.mark.parametrize("algorithm", ["dcbrl", "ma-hql"])
def test_feature_team_round_trip(tmp_path: Path, paper: Scenario, algorithm: str) -> None:
    data = paper.model_dump(mode="json")
    data["options"] |= {"observation": "features", "feature_max_distance": 5}
    sc = parse_scenario(data)
    params = make_params(algorithm)
    result = train(sc, algorithm, params, [3], episodes=40)
    path = save_team(tmp_path / "f.npz", result.learner, algorithm, params, sc, seed=3)
    team = load_team(path)
    assert team.scenario == sc
    layout = team.meta["observation"]
    assert layout == observation_meta(sc)
    assert layout["kind"] == "features" and layout["features"]["max_distance"] == 5
    assert layout["n_observations"] == int(np.prod(layout["features"]["nvec"])) == 2**8 * 9 * 6
    for name, array in result.learner.state().items():
        np.testing.assert_array_equal(team.learner.state()[name][0], array[0])
