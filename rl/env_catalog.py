"""Which environment ids Canary can train on, checked without torch or ManiSkill (the server validates with this).

Gymnasium ids come from Gymnasium's own registry (importing gymnasium pulls no torch). ManiSkill ids come from
a static table of mani_skill 3.0.x's registered tasks, with the downloadable assets each one needs beyond what
the pip package bundles (mani_skill's registry, plus robot models and scene datasets it loads at build time).
Importing mani_skill here would cost seconds and initialise SAPIEN, which the server must not do.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path

# Task id -> asset ids (as `python -m mani_skill.utils.download_asset <id>` names them) that must be present.
MANISKILL_TASKS: dict[str, tuple[str, ...]] = {
    "AnymalC-Reach-v1": ("anymal_c",),
    "AnymalC-Spin-v1": ("anymal_c",),
    "ArchitecTHOR_SceneManipulation-v1": ("AI2THOR",),
    "AssemblingKits-v1": ("assembling_kits",),
    "DrawSVG-v1": (),
    "DrawTriangle-v1": (),
    "Empty-v1": (),
    "FMBAssembly1Easy-v1": (),
    "InsertFlower-v1": ("oakink-v2",),
    "LiftPegUpright-v1": (),
    "MS-AntRun-v1": (),
    "MS-AntWalk-v1": (),
    "MS-CartpoleBalance-v1": (),
    "MS-CartpoleSwingUp-v1": (),
    "MS-HopperHop-v1": (),
    "MS-HopperStand-v1": (),
    "MS-HumanoidRun-v1": (),
    "MS-HumanoidStand-v1": (),
    "MS-HumanoidWalk-v1": (),
    "OpenCabinetDoor-v1": ("partnet_mobility_cabinet",),
    "OpenCabinetDrawer-v1": ("partnet_mobility_cabinet",),
    "PegInsertionSide-v1": (),
    "PickClutterYCB-v1": ("ycb", "pick_clutter_ycb_configs"),
    "PickCube-v1": (),
    "PickCubeSO100-v1": (),
    "PickCubeWidowXAI-v1": ("widowxai",),
    "PickSingleYCB-v1": ("ycb",),
    "PlaceSphere-v1": (),
    "PlugCharger-v1": (),
    "PokeCube-v1": (),
    "PullCube-v1": (),
    "PullCubeTool-v1": (),
    "PushCube-v1": (),
    "PushT-v1": (),
    "PutCarrotOnPlateInScene-v1": ("bridge_v2_real2sim",),
    "PutEggplantInBasketScene-v1": ("bridge_v2_real2sim",),
    "PutSpoonOnTableClothInScene-v1": ("bridge_v2_real2sim",),
    "ReplicaCADPrepareGroceriesTrain_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCADPrepareGroceriesVal_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCADSetTableTrain_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCADSetTableVal_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCADTidyHouseTrain_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCADTidyHouseVal_SceneManipulation-v1": ("ReplicaCAD", "ReplicaCADRearrange"),
    "ReplicaCAD_SceneManipulation-v1": ("ReplicaCAD",),
    "RoboCasaKitchen-v1": ("RoboCasa",),
    "RollBall-v1": (),
    "RotateSingleObjectInHandLevel0-v1": (),
    "RotateSingleObjectInHandLevel1-v1": (),
    "RotateSingleObjectInHandLevel2-v1": ("ycb",),
    "RotateSingleObjectInHandLevel3-v1": ("ycb",),
    "RotateValveLevel0-v1": (),
    "RotateValveLevel1-v1": (),
    "RotateValveLevel2-v1": (),
    "RotateValveLevel3-v1": (),
    "RotateValveLevel4-v1": (),
    "SO100GraspCube-v1": (),
    "SceneManipulation-v1": ("ReplicaCAD",),
    "StackCube-v1": (),
    "StackGreenCubeOnYellowCubeBakedTexInScene-v1": ("bridge_v2_real2sim",),
    "StackPyramid-v1": (),
    "TableTopFreeDraw-v1": (),
    "TriFingerRotateCubeLevel0-v1": (),
    "TriFingerRotateCubeLevel1-v1": (),
    "TriFingerRotateCubeLevel2-v1": (),
    "TriFingerRotateCubeLevel3-v1": (),
    "TriFingerRotateCubeLevel4-v1": (),
    "TurnFaucet-v1": ("partnet_mobility_faucet",),
    "TwoRobotPickCube-v1": (),
    "TwoRobotStackCube-v1": (),
    "UnitreeG1PlaceAppleInBowl-v1": (),
    "UnitreeG1Stand-v1": (),
    "UnitreeG1TransportBox-v1": (),
    "UnitreeGo2-Reach-v1": ("unitree_go2_simplified_locomotion",),
    "UnitreeH1Stand-v1": ("unitree_h1_simplified",),
}

_BACKENDS = ("auto", "gymnasium", "maniskill")


def is_maniskill(env_id: str) -> bool:
    """True for a ManiSkill task id (PickCube-v1, …)."""
    return env_id in MANISKILL_TASKS


def maniskill_assets(env_id: str) -> tuple[str, ...]:
    """The downloadable asset ids a ManiSkill task needs (empty when the pip package bundles everything)."""
    return MANISKILL_TASKS.get(env_id, ())


def _registered_by_maniskill(spec: object) -> bool:
    """True for the ids mani_skill adds to Gymnasium's registry when it is imported (they are ManiSkill tasks)."""
    entry_point = getattr(spec, "entry_point", None)
    entry_point = getattr(entry_point, "func", entry_point)  # mani_skill registers functools.partial(make, …)
    module = entry_point if isinstance(entry_point, str) else getattr(entry_point, "__module__", "") or ""
    return module.startswith("mani_skill")


def gymnasium_ids() -> list[str]:
    """Every Gymnasium id (plugins registered at import included), leaving out ManiSkill's own registrations."""
    import gymnasium

    registry = gymnasium.envs.registry
    return sorted(k for k, spec in registry.items() if not _registered_by_maniskill(spec))


def is_gymnasium(env_id: str) -> bool:
    """True when Gymnasium knows this id (or it names its module, 'pkg.module:Env-v0', imported at make time)."""
    import gymnasium

    spec = gymnasium.envs.registry.get(env_id)
    if spec is not None:
        return not _registered_by_maniskill(spec)
    return ":" in env_id and env_id.split(":", 1)[1] != ""


def validate_env_id(env_id: str, backend: str = "auto") -> None:
    """Raise ValueError naming the id (with close matches) unless `backend` can make `env_id`."""
    if backend not in _BACKENDS:
        raise ValueError(f"unknown env backend '{backend}': expected one of {', '.join(_BACKENDS)}")
    if not isinstance(env_id, str) or not env_id.strip():
        raise ValueError("env id must be a non-empty string")
    in_gym = is_gymnasium(env_id)
    in_ms = is_maniskill(env_id)
    if backend == "gymnasium" and in_gym:
        return
    if backend == "maniskill" and in_ms:
        return
    if backend == "auto" and (in_gym or in_ms):
        return
    candidates: list[str] = []
    if backend in ("auto", "gymnasium"):
        candidates += gymnasium_ids()
    if backend in ("auto", "maniskill"):
        candidates += list(MANISKILL_TASKS)
    close = difflib.get_close_matches(env_id, candidates, n=3, cutoff=0.6)
    if not close:
        lowered = env_id.lower()
        close = [c for c in candidates if lowered in c.lower()][:3]
    hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
    if backend == "gymnasium":
        what = "not a Gymnasium id" + (
            " (it is a ManiSkill task: use backend 'maniskill' or 'auto')" if in_ms else ""
        )
    elif backend == "maniskill":
        what = "not a ManiSkill task" + (
            " (it is a Gymnasium id: use backend 'gymnasium' or 'auto')" if in_gym else ""
        )
    else:
        what = "not a Gymnasium id nor a ManiSkill task"
    raise ValueError(f"unknown env id '{env_id}': {what}{hint}")


# Asset id -> the directory (under ManiSkill's data dir) whose presence mani_skill takes as "downloaded"
# (mani_skill.utils.assets.data: `DataSource.target_path`). A group such as partnet_mobility_cabinet is many
# models under one directory; the directory is what can be checked without importing mani_skill.
MANISKILL_ASSET_PATHS: dict[str, str] = {
    "AI2THOR": "scene_datasets/ai2thor",
    "ReplicaCAD": "scene_datasets/replica_cad_dataset",
    "ReplicaCADRearrange": "scene_datasets/replica_cad_dataset/rearrange",
    "RoboCasa": "scene_datasets/robocasa_dataset",
    "anymal_c": "robots/anymal_c",
    "assembling_kits": "tasks/assembling_kits",
    "bridge_v2_real2sim": "tasks/bridge_v2_real2sim_dataset",
    "oakink-v2": "tasks/oakink-v2",
    "partnet_mobility_cabinet": "partnet_mobility/dataset",
    "partnet_mobility_faucet": "partnet_mobility/dataset",
    "pick_clutter_ycb_configs": "tasks/pick_clutter",
    "unitree_go2_simplified_locomotion": "robots/unitree_go2",
    "unitree_h1_simplified": "robots/unitree_h1",
    "widowxai": "robots/widowxai",
    "ycb": "assets/mani_skill2_ycb",
}


def maniskill_data_dir() -> Path:
    """Where mani_skill looks for downloaded assets on this machine: $MS_ASSET_DIR/data or ~/.maniskill/data."""
    return Path(os.environ.get("MS_ASSET_DIR") or Path.home() / ".maniskill") / "data"


def missing_maniskill_assets(env_id: str, data_dir: Path) -> list[str]:
    """The asset ids a ManiSkill task needs that are not under `data_dir` (empty when all are, or none needed)."""
    return [
        asset
        for asset in maniskill_assets(env_id)
        if asset in MANISKILL_ASSET_PATHS and not (data_dir / MANISKILL_ASSET_PATHS[asset]).exists()
    ]
