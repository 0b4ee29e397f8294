"""Demonstration files: recorded episodes in one NumPy `.npz` a researcher can open without Canary.

docs/demos.md is the format's reference. In short, the episodes are concatenated:

- `observations` [sum(L_i + 1), *obs_shape] float32: each episode's L_i + 1 observations, its first (after reset)
  to its last (the true final one, not an autoreset's), so step t of episode i acts on row o_i + t and lands on
  row o_i + t + 1, with o_i = sum over earlier episodes of (L_j + 1) (Minari's and ManiSkill's layout);
- `actions` [sum L_i, *action_shape], `rewards`, `terminations`, `truncations` [sum L_i], one row per step;
- `episode_lengths` [E]; `success_once`, `success_at_end` [E] where the env reports success (`info["success"]`);
- `metadata`: a JSON string: the format and its version, the env config the episodes ran in, the observation
  and action shapes and dtypes (and the action bounds), what made them (policy, checkpoint, step), the Canary
  version.

Torch-free on purpose: the server reads a file's metadata to refuse, at submission, a `replay_from` whose
shapes do not fit the run's env (`env_shapes` finds the env's without building Canary's vector env).
Loading never unpickles (`allow_pickle=False`), so a demos file cannot run code.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rl.atomic_file import write_atomically
from rl.config import EnvConfig

FORMAT = "canary-demos"
FORMAT_VERSION = 1
ARRAYS = ("observations", "actions", "rewards", "terminations", "truncations", "episode_lengths")
SUCCESS_ARRAYS = ("success_once", "success_at_end")
MAX_METADATA_BYTES = 1 << 20  # a metadata string is a few kB; refuse to parse a huge one


class DemosError(ValueError):
    """A demonstrations file that is missing, unreadable or inconsistent; the message says what is wrong."""


@dataclass
class Demos:
    """Recorded episodes in the file's layout (see the module docstring), with their metadata."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    episode_lengths: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    success_once: np.ndarray | None = None
    success_at_end: np.ndarray | None = None

    @property
    def num_episodes(self) -> int:
        return int(self.episode_lengths.shape[0])

    @property
    def num_transitions(self) -> int:
        return int(self.actions.shape[0])

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(int(d) for d in self.observations.shape[1:])

    @property
    def action_shape(self) -> tuple[int, ...]:
        return tuple(int(d) for d in self.actions.shape[1:])

    def check(self) -> None:
        """Raise DemosError naming the first array whose length or dtype does not fit the others."""
        lengths = self.episode_lengths
        if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or (lengths < 1).any():
            raise DemosError("episode_lengths must be a 1-d array of positive integers")
        steps = int(lengths.sum())
        if self.observations.ndim < 2 or self.observations.shape[0] != steps + self.num_episodes:
            raise DemosError(
                f"observations has {self.observations.shape[0] if self.observations.ndim else 0} rows; "
                f"{self.num_episodes} episodes of {steps} steps in all need {steps + self.num_episodes} "
                "(each episode's steps + 1)"
            )
        if self.observations.dtype != np.float32:
            raise DemosError(f"observations must be float32, got {self.observations.dtype}")
        if self.actions.dtype.kind not in "fiu":
            raise DemosError(f"actions must be numeric, got {self.actions.dtype}")
        for name in ("actions", "rewards", "terminations", "truncations"):
            rows = getattr(self, name).shape[0] if getattr(self, name).ndim else 0
            if rows != steps:
                raise DemosError(f"{name} has {rows} rows; the episodes hold {steps} steps")
        for name in ("rewards", "terminations", "truncations"):
            if getattr(self, name).ndim != 1:
                raise DemosError(f"{name} must be 1-d, got shape {list(getattr(self, name).shape)}")
        if self.terminations.dtype != np.bool_ or self.truncations.dtype != np.bool_:
            raise DemosError("terminations and truncations must be bool")
        if not np.isfinite(self.observations).all() or not np.isfinite(self.rewards).all():
            raise DemosError("observations and rewards must be finite")
        ends = np.cumsum(lengths) - 1
        done = self.terminations | self.truncations
        if not done[ends].all():
            first = int(np.flatnonzero(~done[ends])[0])
            raise DemosError(f"episode {first} does not end with a termination or truncation")
        if done.sum() != self.num_episodes:
            raise DemosError("a termination or truncation falls inside an episode (episode_lengths disagree)")
        for name in SUCCESS_ARRAYS:
            value = getattr(self, name)
            if value is not None and (value.shape != (self.num_episodes,) or value.dtype != np.bool_):
                raise DemosError(f"{name} must be a bool array of one flag per episode ({self.num_episodes})")

    def transitions(self) -> dict[str, np.ndarray]:
        """Every step as a transition: obs, actions, rewards, next_obs, terminations, truncations (each [T, …])."""
        lengths = self.episode_lengths.astype(np.int64)
        # Row of each step's observation: the episode's offset (earlier steps + one final row per episode) + t.
        episode = np.repeat(np.arange(self.num_episodes), lengths)
        rows = np.arange(self.num_transitions) + episode
        return {
            "obs": self.observations[rows],
            "actions": self.actions,
            "rewards": self.rewards.astype(np.float32),
            "next_obs": self.observations[rows + 1],
            "terminations": self.terminations,
            "truncations": self.truncations,
        }


def shapes_metadata(demos: Demos) -> dict[str, Any]:
    """The observation and action entries of the metadata, as the arrays say."""
    return {
        "observation": {"shape": list(demos.obs_shape), "dtype": str(demos.observations.dtype)},
        "action": {"shape": list(demos.action_shape), "dtype": str(demos.actions.dtype)},
    }


def save_demos(demos: Demos, path: str | Path) -> Path:
    """Write `demos` to `path` (.npz, compressed) atomically: a crash never leaves half a file."""
    demos.check()
    path = Path(path)
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        **demos.metadata,
        "episodes": demos.num_episodes,
        "transitions": demos.num_transitions,
    }
    for key, entry in shapes_metadata(demos).items():
        metadata[key] = {**metadata.get(key, {}), **entry}
    arrays: dict[str, np.ndarray] = {name: getattr(demos, name) for name in ARRAYS}
    for name in SUCCESS_ARRAYS:
        if getattr(demos, name) is not None:
            arrays[name] = getattr(demos, name)
    arrays["metadata"] = np.array(json.dumps(metadata, sort_keys=True, allow_nan=False))
    # numpy's stubs read the arrays' keywords as its allow_pickle flag
    return write_atomically(path, lambda handle: np.savez_compressed(handle, **arrays))  # type: ignore[arg-type]


def _open(path: str | Path) -> Any:
    path = Path(path)
    if not path.is_file():
        raise DemosError(f"demos file not found: {path}")
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DemosError(f"cannot read demos file {path}: not a NumPy .npz ({exc})") from exc


def _metadata(archive: Any, path: str | Path) -> dict[str, Any]:
    if "metadata" not in archive.files:
        raise DemosError(f"{path} has no 'metadata' entry: not a Canary demos file")
    try:
        raw = archive["metadata"]
    except ValueError as exc:  # an object array, which would need pickle
        raise DemosError(f"{path}: metadata is not a plain string ({exc})") from exc
    if raw.dtype.kind != "U" or raw.shape != () or raw.nbytes > 4 * MAX_METADATA_BYTES:
        raise DemosError(f"{path}: metadata must be one JSON string")
    try:
        metadata = json.loads(str(raw))
    except ValueError as exc:
        raise DemosError(f"{path}: metadata is not JSON ({exc})") from exc
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise DemosError(f"{path}: metadata does not say format '{FORMAT}'")
    version = metadata.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise DemosError(
            f"{path} is format version {version!r}; this Canary reads up to {FORMAT_VERSION} (upgrade Canary)"
        )
    return metadata


def read_demos_header(path: str | Path) -> dict[str, Any]:
    """A demos file's metadata only (shapes included), without reading its arrays: what submission checks."""
    with _open(path) as archive:
        metadata = _metadata(archive, path)
    for key in ("observation", "action"):
        entry = metadata.get(key)
        if not isinstance(entry, dict) or not isinstance(entry.get("shape"), list):
            raise DemosError(f"{path}: metadata has no {key} shape")
    return metadata


def load_demos(path: str | Path) -> Demos:
    """Read a whole demos file, checked: every array present and consistent with the others and the metadata."""
    with _open(path) as archive:
        metadata = _metadata(archive, path)
        missing = [name for name in ARRAYS if name not in archive.files]
        if missing:
            raise DemosError(f"{path} lacks array(s) {', '.join(missing)}")
        try:
            arrays = {name: archive[name] for name in (*ARRAYS, *SUCCESS_ARRAYS) if name in archive.files}
        except ValueError as exc:
            raise DemosError(f"{path}: an array needs pickle to load ({exc}); refusing it") from exc
    demos = Demos(metadata=metadata, **arrays)
    try:
        demos.check()
    except DemosError as exc:
        raise DemosError(f"{path}: {exc}") from None
    for key, entry in shapes_metadata(demos).items():
        if metadata[key].get("shape") != entry["shape"]:
            raise DemosError(
                f"{path}: metadata says {key} shape {metadata[key].get('shape')}, the arrays hold {entry['shape']}"
            )
    return demos


@dataclass(frozen=True)
class EnvShapes:
    """What one step of an env looks like to Canary's agents: the flat observation and the action shape."""

    obs_shape: tuple[int, ...]
    action_shape: tuple[int, ...]


def env_shapes(env: EnvConfig) -> EnvShapes | None:
    """The observation and action shapes Canary's vector env gives `env`, or None where they cannot be known here.

    A Gymnasium env is made once (no step) to read its spaces: Canary flattens Box and Dict observations to
    [sum of sizes], gives Box actions their shape and Discrete ones the shape []. A ManiSkill task's spaces
    depend on its simulator, which the server does not start: None (the trainer checks them when it starts).
    """
    from rl.env_catalog import is_maniskill

    if env.backend == "maniskill" or (env.backend == "auto" and is_maniskill(env.id)):
        return None
    import gymnasium
    from gymnasium import spaces

    kwargs = dict(env.kwargs)
    try:
        made = gymnasium.make(env.id, **kwargs)
    except Exception:  # an env that cannot be made here: the trainer reports it with its own message
        return None
    try:
        obs_space, action_space = made.observation_space, made.action_space
    finally:
        made.close()
    obs_dim = spaces.flatdim(obs_space) if isinstance(obs_space, spaces.Box | spaces.Dict) else None
    if obs_dim is None:
        return None
    if isinstance(action_space, spaces.Discrete):
        return EnvShapes((obs_dim,), ())
    if isinstance(action_space, spaces.Box):
        return EnvShapes((obs_dim,), (math.prod(action_space.shape),))
    return None


def shape_mismatch(metadata: dict[str, Any], shapes: EnvShapes, *, source: str) -> str | None:
    """What differs between a demos file's shapes and an env's, in a sentence naming both; None when they fit."""
    found = (tuple(metadata["observation"]["shape"]), tuple(metadata["action"]["shape"]))
    wanted = (shapes.obs_shape, shapes.action_shape)
    if found == wanted:
        return None
    parts = []
    for what, have, want in zip(("observation", "action"), found, wanted, strict=True):
        if have != want:
            parts.append(f"{what} shape {list(have)} in the file, {list(want)} in the env")
    env_id = metadata.get("env", {}).get("id") if isinstance(metadata.get("env"), dict) else None
    recorded = f" (recorded on {env_id})" if env_id else ""
    return f"{source}{recorded} does not fit the run's env: " + "; ".join(parts)


def load_fitting_demos(
    path: str | Path, *, env: EnvConfig, shapes: EnvShapes, discrete: bool, source: str
) -> Demos:
    """A demos file read whole and checked against the env the run trains on: its task (ManiSkill's
    demonstrations), its observation and action shapes, discrete or continuous actions. A DemosError whose
    message starts with `source` says what does not fit (what replay_from and bc both need)."""
    demos = load_demos(path)
    mismatch = task_mismatch(demos.metadata, env, source=source)
    if mismatch is not None:
        raise DemosError(mismatch)
    if demos.obs_shape != shapes.obs_shape or demos.action_shape != shapes.action_shape:
        raise DemosError(
            f"{source} does not fit the run's env: the file holds observations {list(demos.obs_shape)} and "
            f"actions {list(demos.action_shape)}, the env has observations {list(shapes.obs_shape)} and "
            f"actions {list(shapes.action_shape)}"
        )
    if discrete != (demos.actions.dtype.kind in "iu"):
        kind = "discrete" if discrete else "continuous"
        raise DemosError(f"{source}: the env's actions are {kind}, the file's are not")
    return demos


REPLAY_ADVICE = (
    "python -m mani_skill.trajectory.replay_trajectory --traj-path FILE.h5 -o state "
    "-c pd_joint_delta_pos --record-rewards"
)
"""How ManiSkill converts its demonstrations to what Canary trains on: flat state observations, normalized
actions and recorded rewards."""


def _maniskill_json(h5_path: Path, json_path: Path | None) -> dict[str, Any]:
    path = json_path if json_path is not None else h5_path.with_suffix(".json")
    if not path.is_file():
        raise DemosError(f"{h5_path}: ManiSkill's metadata {path} is missing (it is written beside the .h5)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DemosError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(data, dict) or not isinstance(data.get("env_info"), dict):
        raise DemosError(f"{path}: no env_info (not a ManiSkill trajectory's metadata)")
    return data


def read_maniskill_trajectories(
    h5_path: str | Path, json_path: str | Path | None = None, *, episodes: int | None = None
) -> Demos:
    """ManiSkill's demonstrations (the .h5 of trajectories and its .json, as mani_skill.utils' RecordEpisode
    writes them) as Demos, or a DemosError that says how to convert them (REPLAY_ADVICE).

    Canary trains on flat state observations (`obs` a dataset, obs_mode `state`), actions in [-1, 1] (a
    normalized control mode such as pd_joint_delta_pos or pd_ee_delta_pose) and rewards (recorded with
    `--record-rewards`). An episode whose last step is neither terminated nor truncated was cut by the
    recorder, so it is stored as truncated there. The metadata keeps the task and control mode, which a run
    replaying the file must match.
    """
    import h5py

    h5_path = Path(h5_path)
    if not h5_path.is_file():
        raise DemosError(f"ManiSkill trajectory file not found: {h5_path}")
    meta = _maniskill_json(h5_path, Path(json_path) if json_path is not None else None)
    env_info = meta["env_info"]
    env_kwargs = dict(env_info.get("env_kwargs") or {})
    listed = [e for e in meta.get("episodes") or [] if isinstance(e, dict) and "episode_id" in e]
    if episodes is not None:
        listed = listed[:episodes]
    if not listed:
        raise DemosError(f"{h5_path}: its metadata lists no episodes")
    control_modes = {e.get("control_mode", env_kwargs.get("control_mode")) for e in listed}
    if len(control_modes) != 1:
        raise DemosError(f"{h5_path}: episodes of several control modes {sorted(map(str, control_modes))}")
    control_mode = control_modes.pop()
    parts: dict[str, list[np.ndarray]] = {name: [] for name in (*ARRAYS, "success")}
    try:
        handle = h5py.File(h5_path, "r")
    except OSError as exc:
        raise DemosError(f"cannot read {h5_path}: not an HDF5 file ({exc})") from exc
    with handle:
        for episode in listed:
            name = f"traj_{episode['episode_id']}"
            if name not in handle:
                raise DemosError(f"{h5_path}: the metadata lists {name}, the file does not hold it")
            group = handle[name]
            obs = group.get("obs")
            if not isinstance(obs, h5py.Dataset):
                kind = "no observations" if obs is None else "dict observations"
                raise DemosError(
                    f"{h5_path}: {name} holds {kind} (obs_mode {env_kwargs.get('obs_mode')!r}); Canary trains "
                    f"on flat state observations: convert with {REPLAY_ADVICE}"
                )
            if "rewards" not in group:
                raise DemosError(
                    f"{h5_path}: {name} was recorded without rewards: convert with {REPLAY_ADVICE}"
                )
            actions = np.asarray(group["actions"], dtype=np.float32)
            if actions.ndim != 2 or np.abs(actions).max(initial=0.0) > 1.0 + 1e-6:
                raise DemosError(
                    f"{h5_path}: {name}'s actions ({control_mode}) are not in [-1, 1], where Canary's agents act: "
                    f"convert them to a normalized control mode with {REPLAY_ADVICE}"
                )
            terminated = np.asarray(group["terminated"], dtype=bool)
            truncated = np.asarray(group["truncated"], dtype=bool)
            if (terminated | truncated)[:-1].any():
                raise DemosError(f"{h5_path}: {name} ends before its last step (a termination inside it)")
            if not (terminated[-1] or truncated[-1]):
                truncated[-1] = True  # cut by the recorder, not by the MDP
            parts["observations"].append(np.asarray(obs, dtype=np.float32).reshape(obs.shape[0], -1))
            parts["actions"].append(actions)
            parts["rewards"].append(np.asarray(group["rewards"], dtype=np.float32))
            parts["terminations"].append(terminated)
            parts["truncations"].append(truncated)
            parts["episode_lengths"].append(np.asarray([actions.shape[0]], dtype=np.int64))
            if "success" in group:
                parts["success"].append(np.asarray(group["success"], dtype=bool))
    joined = {name: np.concatenate(parts[name]) for name in ARRAYS}
    demos = Demos(
        observations=joined["observations"],
        actions=joined["actions"],
        rewards=joined["rewards"],
        terminations=joined["terminations"],
        truncations=joined["truncations"],
        episode_lengths=joined["episode_lengths"],
    )
    if len(parts["success"]) == len(listed):
        demos.success_once = np.asarray([s.any() for s in parts["success"]])
        demos.success_at_end = np.asarray([bool(s[-1]) for s in parts["success"]])
    demos.metadata = {
        "env": {"id": env_info.get("env_id"), "kwargs": {**env_kwargs, "control_mode": control_mode}},
        "action": {"discrete": False, "stored_range": [-1.0, 1.0]},
        "source": {
            "kind": "maniskill",
            "trajectory": str(h5_path.resolve()),
            "source_type": meta.get("source_type"),
            "source_desc": meta.get("source_desc"),
            "max_episode_steps": env_info.get("max_episode_steps"),
        },
    }
    try:
        demos.check()
    except DemosError as exc:
        raise DemosError(f"{h5_path}: {exc}") from None
    return demos


def task_mismatch(metadata: dict[str, Any], env: EnvConfig, *, source: str) -> str | None:
    """For demos converted from ManiSkill's: what differs in task or control mode from the run's env, or None.

    Their actions mean what the control mode says, so a run must name the same one (`env.kwargs.control_mode`);
    files Canary recorded are checked by shapes alone.
    """
    if not isinstance(metadata.get("source"), dict) or metadata["source"].get("kind") != "maniskill":
        return None
    recorded: dict[str, Any] = metadata["env"] if isinstance(metadata.get("env"), dict) else {}
    task = recorded.get("id")
    mode = (recorded.get("kwargs") or {}).get("control_mode")
    if task != env.id:
        return f"{source} holds ManiSkill demonstrations of {task}, the run's env is {env.id}"
    wanted = env.kwargs.get("control_mode")
    if wanted != mode:
        said = f"'{wanted}'" if wanted is not None else "none (the task's default)"
        return (
            f"{source} was recorded with control mode '{mode}', the run's env.kwargs.control_mode is {said}: "
            f"set env.kwargs.control_mode: {mode}"
        )
    return None
