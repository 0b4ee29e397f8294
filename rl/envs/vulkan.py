"""The Vulkan device SAPIEN (ManiSkill's simulator) needs even for state observations: where to find one, and
what to tell the user when there is none."""

from __future__ import annotations

import os
from pathlib import Path

from rl.envs.interface import EnvSetupError

_PROJECT_ROOT = Path(__file__).resolve().parent.parent.parent
VULKAN_ICD = _PROJECT_ROOT / ".vulkan" / "lvp_icd.json"
VULKAN_ERRORS = (
    "failed to find a rendering device",
    "ErrorIncompatibleDriver",
    "Failed to find a supported physical device",
    "does not support Vulkan",
)


def ensure_vulkan_icd() -> None:
    """Point Vulkan at the project's lavapipe ICD (scripts/system-deps.sh) when present and nothing else is set."""
    if "VK_ICD_FILENAMES" not in os.environ and "VK_DRIVER_FILES" not in os.environ and VULKAN_ICD.is_file():
        os.environ["VK_ICD_FILENAMES"] = str(VULKAN_ICD)


def vulkan_help(exc: BaseException) -> EnvSetupError:
    """The error that says which Vulkan driver to install, for a simulator error that means there is none."""
    return EnvSetupError(
        f"ManiSkill found no usable Vulkan device ({exc}). SAPIEN needs one even for state observations: "
        "install a Vulkan driver with VK_KHR_external_semaphore_fd (an NVIDIA driver, or Mesa lavapipe >= 24.3; "
        "on Debian bookworm run `make system-deps`, which unpacks bookworm-backports' lavapipe into .vulkan/), "
        "plus the Vulkan loader (libvulkan1); or set VK_ICD_FILENAMES to the driver's ICD json"
    )
