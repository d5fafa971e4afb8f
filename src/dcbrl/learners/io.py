"""Save and load a trained team: one world of a batched learner, as a documented ``.npz`` file.

The file (``docs/team-file.md``) is a NumPy archive written by ``np.savez_compressed`` and read with
``np.load(..., allow_pickle=False)``: data only, never code. It holds the learner's state arrays of
one world (``learner.state()[name][k]``, shape [N, ...]) under their state names, plus ``meta``: a
uint8 array of UTF-8 JSON with the format name and version, the algorithm, its parameters, the
scenario, the seed, the episodes trained and the package version, and (version 2) what o^p is:
the observation kind and, for features, the layout of the exact feature index (the rows of the
tables). Version 3 adds DCBRL's sender reputation (``trust_up``, ``trust_down``,
``trust_origin``: SPEC 6.4), the vector case bases of similarity retrieval (``vcb_*``: SPEC 6.5)
and stores case actions as int8 (the smallest lossless integer for the actions, widened to the
learner's int64 on load). Version 4 adds the baselines' sender reputation of their Q-entries
(``trust_up``, ``trust_down``). Version 5 adds DCBRL's finder of each case (``trust_finder``)
and its first-hand reputation (``trust_first_up``, ``trust_first_down``: the finder defences,
SPEC 6.4). Older files still load (the team then starts with a fresh reputation; before version
5 a merged case's finder is its sender, the most the file knows). Everything read is checked;
a file that is not a valid team file raises `TeamFileError` naming the problem.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from dcbrl.envs.scenario import Scenario, format_validation_error
from dcbrl.errors import InputError
from dcbrl.learners import KeySpace, Learner, make_learner, make_params
from dcbrl.learners.params import ALGORITHMS, LearnerParams
from dcbrl.limits import MAX_META_BYTES, MAX_SEED, check_input_file, describe
from dcbrl.streams import world_generators

FORMAT = "dcbrl-team"
#: Version 2 added `meta["observation"]` (observation kind and feature layout); version 3 DCBRL's
#: sender reputation, vector case bases and int8 case actions; version 4 the baselines' sender
#: reputation; version 5 DCBRL's case finders and first-hand reputation.
FORMAT_VERSION = 5
#: Versions this reader loads: 1 (before feature observations; o^p a cell code), 2 to 5.
READABLE_VERSIONS = (1, 2, 3, 4, 5)
#: State arrays a version added, by algorithm (absent from older files: the learner keeps its
#: fresh ones).
STATE_SINCE: dict[int, dict[str, tuple[str, ...]]] = {
    3: {"dcbrl": ("trust_up", "trust_down", "trust_origin")},
    4: {a: ("trust_up", "trust_down") for a in ("ma-ql", "ma-lql", "ma-hql")},
    5: {"dcbrl": ("trust_finder", "trust_first_up", "trust_first_down")},
}
#: Case actions, stored (version 3) as int8 when every action fits.
ACTION_ARRAYS = ("cb_action", "vcb_action")
META_KEY = "meta"
META_FIELDS = (
    "format", "format_version", "algorithm", "params", "scenario", "seed", "episodes_trained",
    "package_version",
)
#: Fields a version adds to `META_FIELDS`.
META_FIELDS_SINCE = {2: ("observation",)}


#: Axes of a state array [N, ...] in the file, by the learner's ndim [B, N, ...].
_AXES = {3: "agents, observations", 4: "agents, observations, actions"}


class TeamFileError(InputError):
    """A file that is not a readable, valid dcbrl team file; the message says what is wrong."""


@dataclass(frozen=True)
class LoadedTeam:
    """A team read from a file: a B = 1 learner with the saved state, and what it came from."""

    algorithm: str
    params: LearnerParams
    scenario: Scenario
    learner: Learner
    meta: dict[str, Any]


def package_version() -> str:
    try:
        return version("dcbrl")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


def observation_meta(scenario: Scenario) -> dict[str, Any]:
    """`meta["observation"]`: the kind of o^p, the number of codes O (the tables' rows) and, for
    features (SPEC 6.5), the exact index's layout: per-feature value counts ``nvec`` and first
    values ``start`` (feature 0 least significant) and the distance clip."""
    layout = scenario.feature_layout
    features = None if layout is None else {
        "nvec": [int(v) for v in layout.nvec], "start": [int(v) for v in layout.start],
        "max_distance": layout.max_distance,
    }
    return {"kind": scenario.options.observation, "n_observations": scenario.n_observations,
            "features": features}


def key_space(scenario: Scenario) -> KeySpace | None:
    """The vector form of the scenario's o^p (features, SPEC 6.5), None for cells."""
    layout = scenario.feature_layout
    return None if layout is None else KeySpace.of_space(layout.space())


def file_dtype(name: str, dtype: np.dtype[Any], n_actions: int, version: int) -> np.dtype[Any]:
    """The dtype of a state array in a file of `version`: case actions int8 from version 3
    (when the actions fit), else the learner's."""
    if version >= 3 and name in ACTION_ARRAYS and n_actions <= np.iinfo(np.int8).max:
        return np.dtype(np.int8)
    return dtype


def team_arrays(learner: Learner, world: int) -> dict[str, NDArray[Any]]:
    """World `world`'s state arrays [N, ...] (copies), by state name."""
    arrays = learner.state()
    n_worlds = next(iter(arrays.values())).shape[0]
    if not 0 <= world < n_worlds:
        raise IndexError(f"world {world} out of range: the learner has {n_worlds} worlds")
    return {name: np.array(a[world]) for name, a in arrays.items()}


def carry_state(init: Learner, learner: Learner) -> None:
    """Start every world of `learner` from the trained team `init` (transfer): its state arrays
    (Q-tables, case bases) copied world by world when both have B worlds, else world 0 of a
    B = 1 `init` into each world. Raises ValueError when the algorithms' states or the shapes
    [N, O, ...] differ (another algorithm, team size, observation space)."""
    src, dst = init.state(), learner.state()
    if set(src) != set(dst):
        raise ValueError(f"init: state arrays {sorted(src)} do not match {sorted(dst)} "
                         "(another algorithm?)")
    carried = {}
    for name, want in dst.items():
        got = src[name]
        if got.shape[1:] != want.shape[1:] or got.shape[0] not in (1, want.shape[0]):
            raise ValueError(
                f"init: state {name!r} of shape {got.shape} cannot start worlds of shape "
                f"{want.shape} ([worlds, agents, observations, ...]: the same team and "
                "observation space, and 1 world or one per seed)"
            )
        carried[name] = np.broadcast_to(got, want.shape).astype(want.dtype)
    learner.load_state(carried)


def save_team(
    path: str | Path,
    learner: Learner,
    algorithm: str,
    params: LearnerParams,
    scenario: Scenario,
    *,
    world: int = 0,
    seed: int | None = None,
    episodes_trained: int = 0,
) -> Path:
    """Write world `world` of `learner` to `path` (exactly that name) and return the path.

    The file is written to a temporary name beside `path` and renamed, so a crash never leaves a
    half-written team file under the final name.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r} (known: {', '.join(ALGORITHMS)})")
    arrays = team_arrays(learner, world)
    arrays = {name: a.astype(file_dtype(name, a.dtype, scenario.n_actions, FORMAT_VERSION))
              for name, a in arrays.items()}
    if META_KEY in arrays:
        raise ValueError(f"the learner has a state array named {META_KEY!r}, which is reserved")
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm,
        "params": params.model_dump(mode="json"),
        "scenario": scenario.model_dump(mode="json"),
        "seed": seed,
        "episodes_trained": episodes_trained,
        "package_version": package_version(),
        "observation": observation_meta(scenario),
    }
    encoded = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, allow_pickle=False, **{META_KEY: encoded}, **arrays)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


#: The first bytes of a zip archive (an .npz file is one).
_ZIP_MAGIC = b"PK\x03\x04"
#: Bytes an .npy entry may hold beyond its array's data (the header).
_NPY_HEADER_SLACK = 64 * 1024


def _open_archive(path: Path) -> np.lib.npyio.NpzFile:
    """The archive, opened lazily (entries are read one by one, after their size is checked)."""
    try:
        p = check_input_file(path, "team file", max_bytes=2**40)
    except InputError as err:
        raise TeamFileError(str(err)) from None
    try:
        with p.open("rb") as f:
            head = f.read(4)
    except OSError as err:
        raise TeamFileError(f"{path}: cannot be read ({err.strerror})") from None
    if head == b"\x93NUM":
        raise TeamFileError(f"{path}: a single .npy array, not an .npz team file")
    if head != _ZIP_MAGIC:
        raise TeamFileError(
            f"{path}: not a team file: a team file is an .npz (zip) archive, and this file "
            f"starts with {head!r}"
        )
    try:
        archive = np.load(p, allow_pickle=False)
    except Exception as err:  # zipfile.BadZipFile, OSError...
        raise TeamFileError(
            f"{path}: not a readable .npz team file (corrupt or truncated?): {_name(err)}: {err}"
        ) from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise TeamFileError(f"{path}: not an .npz team file")
    return archive


def _read_entry(
    path: Path, archive: np.lib.npyio.NpzFile, name: str, max_bytes: int
) -> NDArray[Any]:
    """One entry, refused before it is decompressed when larger than `max_bytes` (plus header)."""
    if archive.zip is None:
        raise TeamFileError(f"{path}: the archive is closed")
    info = archive.zip.getinfo(f"{name}.npy")
    if info.file_size > max_bytes + _NPY_HEADER_SLACK:
        raise TeamFileError(
            f"{path}: entry {name!r} holds {info.file_size} bytes, more than the {max_bytes} "
            "its scenario and algorithm give"
        )
    try:
        return np.asarray(archive[name])
    except Exception as err:  # zlib.error, EOFError, ValueError (pickled/object data)...
        raise TeamFileError(
            f"{path}: entry {name!r} is not a readable array (corrupt or truncated?): "
            f"{_name(err)}: {err}"
        ) from None


def _name(err: BaseException) -> str:
    """The exception's type, with its module unless builtin (``zlib.error``, ``EOFError``)."""
    kind = type(err)
    return kind.__name__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__name__}"


def _read_meta(path: Path, archive: np.lib.npyio.NpzFile) -> dict[str, Any]:
    """Decode and check the `meta` entry: format, version and the fields version 1 requires."""
    if META_KEY not in archive.files:
        keys = ", ".join(sorted(archive.files)) or "none"
        raise TeamFileError(f"{path}: not a dcbrl team file: no {META_KEY!r} entry (keys: {keys})")
    raw = _read_entry(path, archive, META_KEY, MAX_META_BYTES)
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise TeamFileError(
            f"{path}: 'meta' must be a 1-D uint8 array of UTF-8 JSON, got {raw.dtype} {raw.shape}"
        )
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise TeamFileError(f"{path}: 'meta' is not UTF-8 JSON ({err})") from None
    except RecursionError:
        raise TeamFileError(f"{path}: 'meta' is JSON nested too deeply") from None
    if not isinstance(meta, dict):
        raise TeamFileError(f"{path}: 'meta' must be a JSON object")
    if meta.get("format") != FORMAT:
        raise TeamFileError(
            f"{path}: not a dcbrl team file: meta format is {meta.get('format')!r}, "
            f"expected {FORMAT!r}"
        )
    version = meta.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_VERSIONS)
        raise TeamFileError(
            f"{path}: team file format version {version!r} is not supported "
            f"(this dcbrl reads versions {readable})"[:300]
        )
    required = list(META_FIELDS)
    for since, added in META_FIELDS_SINCE.items():
        if version >= since:
            required += added
    missing = [f for f in required if f not in meta]
    if missing:
        raise TeamFileError(f"{path}: meta lacks {', '.join(missing)}")
    if meta["algorithm"] not in ALGORITHMS:
        raise TeamFileError(
            f"{path}: unknown algorithm {meta['algorithm']!r} (known: {', '.join(ALGORITHMS)})"
        )
    seed, episodes = meta["seed"], meta["episodes_trained"]
    if seed is not None and (
        not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED
    ):
        raise TeamFileError(
            f"{path}: meta seed must be a non-negative integer (at most 2**63-1) or null, "
            f"got {seed!r}"[:300]
        )
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 0:
        raise TeamFileError(
            f"{path}: meta episodes_trained must be a non-negative integer, got {episodes!r}"[:300]
        )
    return meta


def _read_state(
    path: Path,
    archive: np.lib.npyio.NpzFile,
    expected: dict[str, NDArray[Any]],
    n_actions: int,
    version: int,
    algorithm: str,
) -> dict[str, NDArray[Any]]:
    """The file's arrays: exactly the learner's state names (less those a later version added),
    shapes [N, ...] and dtypes (`file_dtype`), widened to the learner's dtypes; each is refused
    unread when it is larger than the array it must fill."""
    later = {name for since, added in STATE_SINCE.items() if version < since
             for name in added.get(algorithm, ())}
    wanted = {name: want for name, want in expected.items() if name not in later}
    names = set(archive.files) - {META_KEY}
    if names != set(wanted):
        raise TeamFileError(
            f"{path}: state arrays {sorted(names)} do not match the {sorted(wanted)} of this "
            f"algorithm (format version {version})"
        )
    entries: dict[str, NDArray[Any]] = {}
    for name, want in wanted.items():
        got = _read_entry(path, archive, name, want[0].nbytes)
        if got.shape != want.shape[1:]:
            raise TeamFileError(
                f"{path}: array {name!r} has shape {got.shape}, but the scenario and parameters "
                f"give {want.shape[1:]} ({_AXES.get(want.ndim, 'agents, ...')})"
            )
        dtype = file_dtype(name, want.dtype, n_actions, version)
        if got.dtype != dtype:
            raise TeamFileError(f"{path}: array {name!r} has dtype {got.dtype}, expected {dtype}")
        entries[name] = got.astype(want.dtype)
    _check_values(path, entries, n_actions)
    return entries


def _check_values(path: Path, entries: dict[str, NDArray[Any]], n_actions: int) -> None:
    """What the kernels rely on: finite tables, case actions in range, each vector case's key
    finite and its exact code valid and unique, senders in range."""
    for name in ("q", "vcb_keys", "trust_up", "trust_down", "trust_first_up",
                 "trust_first_down"):
        if name in entries and not np.isfinite(entries[name]).all():
            raise TeamFileError(f"{path}: array {name!r} holds non-finite values")
    for name, present_name in (("cb_action", "cb_present"), ("vcb_action", "vcb_present")):
        if name in entries:
            acts = entries[name][entries[present_name]]
            if acts.size and (acts.min() < 0 or acts.max() >= n_actions):
                raise TeamFileError(
                    f"{path}: array {name!r} holds actions outside 0..{n_actions - 1}"
                )
    for name in ("trust_origin", "trust_finder"):
        if name in entries:
            agents, n_agents = entries[name], entries["trust_up"].shape[0]
            if agents.size and (agents.min() < -1 or agents.max() >= n_agents):
                raise TeamFileError(f"{path}: array {name!r} names agents outside "
                                    f"-1..{n_agents - 1}")
    if "vcb_code" in entries:
        codes = entries["vcb_code"]
        for n in range(codes.shape[0]):
            held = codes[n][entries["vcb_present"][n] & (codes[n] >= 0)]
            if np.unique(held).size != held.size:
                raise TeamFileError(f"{path}: array 'vcb_code' holds one key twice (agent {n})")


def load_team(path: str | Path) -> LoadedTeam:
    """Read a team file into a B = 1 learner with the saved state; `TeamFileError` if invalid.

    The learner's random streams are fresh, derived from the saved seed; the saved team's stream
    position is not stored, so training on from a loaded team is not draw-for-draw the same as
    training on without saving.
    """
    p = Path(path)
    with _open_archive(p) as archive:
        meta = _read_meta(p, archive)
        algorithm: str = meta["algorithm"]
        params, scenario = _meta_models(p, algorithm, meta)
        if "observation" in meta and meta["observation"] != observation_meta(scenario):
            raise TeamFileError(
                f"{p}: meta observation {json.dumps(meta['observation'])[:200]} does not match "
                f"its scenario's {json.dumps(observation_meta(scenario))}"
            )
        learner = _fresh_learner(algorithm, params, scenario, meta["seed"])
        expected = learner.state()
        entries = _read_state(p, archive, expected, scenario.n_actions, meta["format_version"],
                              algorithm)
        _check_codes(p, learner, entries)
    if "trust_origin" in entries and "trust_finder" not in entries:  # before version 5
        entries["trust_finder"] = entries["trust_origin"]  # the most the file knows
    learner.load_state({name: entries[name][None] if name in entries else array
                        for name, array in expected.items()})
    return LoadedTeam(algorithm, params, scenario, learner, meta)


def _check_codes(p: Path, learner: Learner, entries: dict[str, NDArray[Any]]) -> None:
    """A discrete vector case's exact code must be its key's (the index and the key agree)."""
    space = getattr(learner, "key_space", None)
    if "vcb_code" not in entries or space is None:
        return
    present, codes, keys = entries["vcb_present"], entries["vcb_code"], entries["vcb_keys"]
    if space.nvec is None:
        if (codes[present] != -1).any():
            raise TeamFileError(f"{p}: array 'vcb_code' gives continuous keys a code (not -1)")
        return
    radix = np.ones(space.n_features, np.int64)
    radix[1:] = np.cumprod(space.nvec[:-1])
    values = np.rint(keys).astype(np.int64) - space.low.astype(np.int64)[None, :, None]
    in_range = ((values >= 0) & (values < space.nvec[None, :, None])).all(axis=1)
    expect = (values * radix[None, :, None]).sum(axis=1)
    bad = present & ~(in_range & (expect == codes) & (np.rint(keys) == keys).all(axis=1))
    if bad.any():
        n, c = np.argwhere(bad)[0]
        raise TeamFileError(f"{p}: vector case {c} of agent {n}: its code {codes[n, c]} is not "
                            "the exact code of its key")


def _meta_models(p: Path, algorithm: str, meta: dict[str, Any]) -> tuple[LearnerParams, Scenario]:
    """The parameters and scenario of the meta, validated (limits included) before any array."""
    if not isinstance(meta["params"], dict) or not isinstance(meta["scenario"], dict):
        raise TeamFileError(f"{p}: meta params and scenario must be JSON objects")
    try:
        params = make_params(algorithm, meta["params"])
    except ValidationError as err:
        detail = describe(err).replace("\n", "; ")
        raise TeamFileError(f"{p}: invalid {algorithm} parameters in meta: {detail}") from None
    try:
        scenario = Scenario.model_validate(meta["scenario"])
    except ValidationError as err:
        raise TeamFileError(format_validation_error(err, f"{p}: meta scenario")) from None
    return params, scenario


def _fresh_learner(
    algorithm: str, params: LearnerParams, scenario: Scenario, seed: int | None
) -> Learner:
    """A B = 1 learner of the team's shape, its streams derived from the saved seed."""
    generators = world_generators([seed], "learner") if seed is not None else [
        np.random.default_rng()
    ]
    return make_learner(
        algorithm,
        params,
        scenario.n_agents,
        scenario.n_observations,
        scenario.n_actions,
        generators,
        key_space(scenario),
    )
