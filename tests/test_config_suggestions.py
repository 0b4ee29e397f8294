"""An unknown key in a run config says what it probably meant, at whatever level it sits (issue 14).

Pydantic alone answers "Extra inputs are not permitted"; a user who brings `learning_rate` from SB3 or
misspells `batch_size` gets the valid names at that level instead, in the model's error, the API's 422 and
`canary submit`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from canary.commands.submit import read_config
from canary.errors import CanaryError
from rl.config import KEY_ALIASES, RunConfig, SACConfig

CONFIG: dict[str, Any] = {"algo": "sac", "env": {"id": "Pendulum-v1"}, "total_timesteps": 2000}


def errors_of(config: dict[str, Any]) -> list[dict[str, Any]]:
    with pytest.raises(ValidationError) as caught:
        RunConfig.model_validate(config)
    return [dict(err) for err in caught.value.errors(include_url=False)]


def unknown_key_error(config: dict[str, Any], loc: tuple[str, ...]) -> str:
    """The message of the error at `loc`, which must still be pydantic's extra_forbidden at the key itself."""
    found = [err for err in errors_of(config) if err["loc"] == loc]
    assert len(found) == 1, errors_of(config)
    assert found[0]["type"] == "extra_forbidden"
    return str(found[0]["msg"])


def test_misspelt_key_suggests_the_field_at_its_level() -> None:
    message = unknown_key_error({**CONFIG, "sac": {"bach_size": 64}}, ("sac", "bach_size"))
    assert message.startswith("unknown key 'sac.bach_size'; did you mean 'sac.batch_size'")


def test_alias_from_other_libraries_suggests_both_sac_learning_rates() -> None:
    message = unknown_key_error({**CONFIG, "sac": {"learning_rate": 1e-3}}, ("sac", "learning_rate"))
    assert message == "unknown key 'sac.learning_rate'; did you mean 'sac.policy_lr' or 'sac.q_lr'?"
    # PPO does have learning_rate: it stays valid there.
    ppo = RunConfig.model_validate({**CONFIG, "algo": "ppo", "ppo": {"learning_rate": 1e-3}})
    assert ppo.ppo is not None
    assert ppo.ppo.learning_rate == 1e-3
    ppo_message = unknown_key_error({**CONFIG, "algo": "ppo", "ppo": {"n_epochs": 3}}, ("ppo", "n_epochs"))
    assert "'ppo.update_epochs'" in ppo_message


def test_alias_table_names_only_fields_that_exist() -> None:
    import rl.config as config_module

    for model_name, table in KEY_ALIASES.items():
        model = getattr(config_module, model_name)
        for key, targets in table.items():
            assert key not in model.model_fields, (model_name, key)
            for target in targets:
                head, _, tail = target.partition(".")
                assert head in model.model_fields, (model_name, target)
                if tail:
                    section = config_module._section_model(model.model_fields[head].annotation)
                    assert section is not None, (model_name, target)
                    assert tail in section.model_fields, (model_name, target)


def test_nested_level_names_the_whole_path() -> None:
    config = {**CONFIG, "sac": {"replay": {"kindd": "her"}}, "collapse": {"mitigation": {"lr_scal": 0.5}}}
    assert (
        unknown_key_error(config, ("sac", "replay", "kindd"))
        == "unknown key 'sac.replay.kindd'; did you mean 'sac.replay.kind'?"
    )
    assert "did you mean 'collapse.mitigation.lr_scale'" in unknown_key_error(
        config, ("collapse", "mitigation", "lr_scal")
    )
    # A section validated on its own names the key from its own level.
    with pytest.raises(ValidationError, match=r"unknown key 'bach_size'; did you mean 'batch_size'"):
        SACConfig.model_validate({"bach_size": 1})


def test_top_level_flat_hyperparameter_points_into_its_section() -> None:
    message = unknown_key_error({**CONFIG, "env_id": "Pendulum-v1"}, ("env_id",))
    assert message == "unknown key 'env_id'; did you mean 'env.id'?"
    assert "'sac.gamma'" in unknown_key_error({**CONFIG, "gamma": 0.9}, ("gamma",))


def test_key_with_no_close_match_names_the_path_and_suggests_nothing() -> None:
    message = unknown_key_error({**CONFIG, "sac": {"zzqqxx": 1}}, ("sac", "zzqqxx"))
    assert message == "unknown key 'sac.zzqqxx': the 'sac' section has no field like it"
    top = unknown_key_error({**CONFIG, "{zzqqxx}": 1}, ("{zzqqxx}",))
    assert top == "unknown key '{zzqqxx}': the top level has no field like it"


def test_other_errors_beside_an_unknown_key_keep_their_messages() -> None:
    errors = errors_of({**CONFIG, "total_timesteps": -5, "sac": {"bach_size": 64, "tau": 7}})
    by_loc = {err["loc"]: err for err in errors}
    assert by_loc[("total_timesteps",)]["type"] == "greater_than"
    assert by_loc[("sac", "tau")]["msg"] == "Input should be less than or equal to 1"
    assert by_loc[("sac", "tau")]["ctx"] == {"le": 1.0}
    # A field validator's own ValueError comes through rebuilt as it was.
    wide = errors_of({**CONFIG, "sac": {"hidden_sizes": [65536, 65536], "bach_size": 1}})
    [hidden] = [err for err in wide if err["loc"] == ("sac", "hidden_sizes")]
    assert hidden["type"] == "value_error"
    assert "weights between hidden layers; the limit is" in hidden["msg"]


def test_submit_422_names_the_suggestion_and_stores_nothing(client: TestClient) -> None:
    response = client.post(
        "/api/jobs",
        json={"config": {**CONFIG, "sac": {"learning_rate": 1e-3}}},
        headers=client.auth_headers,  # type: ignore[attr-defined]
    )
    assert response.status_code == 422, response.text
    [error] = [e for e in response.json()["detail"] if e["loc"] == ["body", "config", "sac", "learning_rate"]]
    assert error["msg"] == "unknown key 'sac.learning_rate'; did you mean 'sac.policy_lr' or 'sac.q_lr'?"
    assert client.get("/api/jobs").json()["total"] == 0


def test_canary_submit_names_the_suggestion(tmp_path: Path) -> None:
    path = tmp_path / "typo.yaml"
    path.write_text("algo: sac\nenv: {id: Pendulum-v1}\ntotal_timesteps: 2000\nsac: {bach_size: 64}\n")
    with pytest.raises(CanaryError, match=r"sac\.bach_size: unknown key 'sac\.bach_size'; did you mean"):
        read_config(str(path))
