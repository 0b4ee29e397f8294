"""The torch-free env catalog the server validates submissions with."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rl.env_catalog import is_maniskill, maniskill_assets, validate_env_id


def test_known_ids_pass() -> None:
    for env_id in ("CartPole-v1", "Pendulum-v1", "HalfCheetah-v5", "PickCube-v1", "PushCube-v1"):
        validate_env_id(env_id)
    validate_env_id("PickCube-v1", "maniskill")
    validate_env_id("CartPole-v1", "gymnasium")


def test_unknown_id_names_it_and_suggests() -> None:
    with pytest.raises(ValueError, match="unknown env id 'CartPol-v1'") as info:
        validate_env_id("CartPol-v1")
    message = str(info.value)
    assert message.startswith("unknown env id 'CartPol-v1': not a Gymnasium id nor a ManiSkill task")
    assert "did you mean 'CartPole-v1'" in message


def test_wrong_backend_says_which_backend_has_it() -> None:
    with pytest.raises(ValueError, match="it is a ManiSkill task"):
        validate_env_id("PickCube-v1", "gymnasium")
    with pytest.raises(ValueError, match="it is a Gymnasium id"):
        validate_env_id("CartPole-v1", "maniskill")
    with pytest.raises(ValueError, match="unknown env backend 'mujoco'"):
        validate_env_id("CartPole-v1", "mujoco")


def test_maniskill_table() -> None:
    assert is_maniskill("PickCube-v1")
    assert not is_maniskill("CartPole-v1")
    assert maniskill_assets("PickSingleYCB-v1") == ("ycb",)
    assert maniskill_assets("PickCube-v1") == ()


def test_catalog_imports_no_torch() -> None:
    code = "import sys, rl.env_catalog as c; c.validate_env_id('CartPole-v1'); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
