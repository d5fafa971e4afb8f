"""Experiment configs: validation with named errors, sweeps as cartesian products, identity."""

from __future__ import annotations

from pathlib import Path

import pytest

from dcbrl.experiments.config import ConfigError, ExperimentConfig, load_config, plan


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return path


def test_default_config_is_the_paper_experiment() -> None:
    p = plan(ExperimentConfig())
    assert p.scenario.name == "paper"
    assert p.episodes == 3000
    assert sorted(v.algorithm for v in p.variants) == ["dcbrl", "ma-hql", "ma-lql", "ma-ql"]
    assert len(p.runs) == 4 * 30
    assert len({r.run_id for r in p.runs}) == len(p.runs)


def test_sweep_is_the_cartesian_product(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, """
seeds = 2
[channel]
delay = [0, 2]
[algorithms.dcbrl]
p_cb = [0.5, 0.9]
trust_down = [0.1, 0.2, 0.3]
[algorithms.ma-ql]
"""))
    p = plan(cfg)
    dcbrl = [v for v in p.variants if v.algorithm == "dcbrl"]
    assert len(dcbrl) == 2 * 3 * 2
    assert {(v.values["p_cb"], v.values["trust_down"], v.values["channel.delay"]) for v in dcbrl} \
        == {(a, b, c) for a in (0.5, 0.9) for b in (0.1, 0.2, 0.3) for c in (0, 2)}
    assert {v.params.p_cb for v in dcbrl} == {0.5, 0.9}  # type: ignore[attr-defined]
    maql = [v for v in p.variants if v.algorithm == "ma-ql"]
    assert [v.values for v in maql] == [{"channel.delay": 0}, {"channel.delay": 2}]
    assert len(p.runs) == (12 + 2) * 2


def test_identity_ignores_output_and_chunk_but_not_parameters() -> None:
    a = plan(ExperimentConfig(seeds=3, out="x", chunk=1))
    b = plan(ExperimentConfig(seeds=3, out="y", chunk=7))
    c = plan(ExperimentConfig(seeds=3, algorithms={"dcbrl": {"p_cb": 0.5}}))
    assert a.config_hash == b.config_hash
    assert a.config_hash != c.config_hash


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("seeds = -3", "seeds"),
        ("episodes = 0", "episodes"),
        ("[algorithms.sarsa]", "unknown algorithm 'sarsa'"),
        ("[algorithms.dcbrl]\np_cbb = 0.5", "algorithms.dcbrl.p_cbb: unknown parameter"),
        ("[algorithms.dcbrl]\np_cb = 1.5", "algorithms.dcbrl.p_cb"),
        ("[algorithms.dcbrl]\np_cb = []", "empty list"),
        ("[channel]\ndrop = 2.0", "channel.drop"),
        ("[channel]\nlatency = 2", "channel.latency: unknown parameter"),
        ("colour = 'red'", "colour"),
        ("scenario = 'no-such-scenario'", "no-such-scenario"),
        ("seeds = 'many'", "seeds"),
        ("seeds = []", "an empty list of seeds"),
        ("seeds = [0, 3, 0]", "a seed is repeated"),
        ("[algorithms.dcbrl]\np_cb = [0.5, 0.5]", "algorithms.dcbrl.p_cb: a value is repeated"),
        ("[channel]\ndelay = [1, 2, 1]", "channel.delay: a value is repeated"),
        # strict types and the limits of dcbrl.limits (docs/experiments.md, "Limits")
        ("seeds = true", "seeds: must be a count 1..10000"),
        ("seeds = 1000000000", "the count 1000000000 is out of range"),
        ("seeds = [9223372036854775808]", "seeds[0] is 9223372036854775808"),
        ("seeds = [9223372036854775807]\nepisodes = 100001", "episodes"),
        ("chunk = '5'", "chunk"),
        ("save_teams = 10001", "save_teams"),
        ("[algorithms.ma-ql]\nshare = 'yes'", "algorithms.ma-ql.share"),
        ("[algorithms.ma-ql]\nepsilon = nan", "NaN"),
        ("[algorithms.ma-lql]\nt0 = inf", "algorithms.ma-lql.t0"),
        ("[algorithms.ma-ql]\nalpha = true", "algorithms.ma-ql.alpha"),
        ("[channel]\ndelay = 1001", "channel.delay must be in 0..1000"),
        ("[channel]\ndelay = true", "channel.delay must be a whole number"),
        ("[channel]\ndrop = '0.5'", "channel.drop must be a number"),
        ("[channel]\nrange = [1, 129]", "channel.range must be in 0..128"),
        ('out = "a\\u0000b"', "NUL"),
    ],
)
def test_bad_configs_are_refused_naming_the_problem(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        plan(load_config(write(tmp_path, text)))
    assert needle in str(err.value)


def test_malformed_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "seeds = [1, 2"))
    with pytest.raises(ConfigError, match="no such experiment file"):
        load_config(tmp_path / "missing.toml")


def test_scenario_path_is_relative_to_the_experiment_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "s.toml").write_text(
        'name = "mine"\nwidth = 3\nheight = 1\n[[agents]]\nstart = [0, 0]\ntarget = [0, 2]\n'
        "[[phases]]\nepisodes = 5\n"
    )
    exp = tmp_path / "sub" / "e.toml"
    exp.write_text('scenario = "s.toml"\nseeds = 1\n')
    p = plan(load_config(exp), exp.parent)
    assert p.scenario.name == "mine" and p.episodes == 5


def test_a_sweep_is_counted_before_it_is_built(tmp_path: Path) -> None:
    """100^5 variants are refused from the lists' lengths, at once (no product is built)."""
    values = str([round(0.01 * i, 2) for i in range(100)])
    keys = ("alpha", "gamma", "epsilon", "alpha1", "alpha2")
    text = "seeds = 1\n[algorithms.ma-ql]\n" + "".join(f"{k} = {values}\n" for k in keys)
    with pytest.raises(ConfigError, match="10000000000 variants x 1 seeds"):
        plan(load_config(write(tmp_path, text)))
    text = "seeds = 1\n[channel]\n" + "".join(f"{k} = {list(range(101))}\n"
                                                for k in ("delay", "range"))
    with pytest.raises(ConfigError, match=r"more than 10000 combinations \(101 x 101\)"):
        plan(load_config(write(tmp_path, text)))
    text = "seeds = 100\n[algorithms.ma-ql]\n" + "".join(f"{k} = {values}\n" for k in keys[:2])
    with pytest.raises(ConfigError, match="10000 variants x 100 seeds = 1000000 runs"):
        plan(load_config(write(tmp_path, text)))


def test_a_byte_order_mark_is_ignored_and_a_directory_named(tmp_path: Path) -> None:
    path = tmp_path / "exp.toml"
    path.write_bytes(b"\xef\xbb\xbfseeds = 2\n")
    assert load_config(path).seed_list == [0, 1]
    with pytest.raises(ConfigError, match="a directory, not a experiment file|a directory"):
        load_config(tmp_path)
