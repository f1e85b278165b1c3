"""Config dataclass, its YAML mirrors, logging, devices."""

from __future__ import annotations

import csv

import pytest
import torch

from dataclasses import fields

from rl.cli import compose
from rl.config import plain
from rl.critics import CQLLatentConfig, CriticConfig, MCConfig, train_critic
from rl.policies.features import task_frame, with_task_frame
from rl.device import resolve_device

from tests.rl.synthetic_decisions import make_gym_decisions


@pytest.mark.parametrize("name,schema", [("mc", MCConfig), ("cql_latent", CQLLatentConfig)])
def test_the_critic_group_composes_its_schemas_defaults_and_holds_only_its_own_fields(name, schema) -> None:
    composed = compose("train_critic", [f"critic={name}", "dataset=unused"]).critic
    assert type(composed) is schema and composed == schema()
    assert composed.to_dict() == schema().to_dict() == plain(composed)
    assert CriticConfig.from_dict(composed.to_dict()) == schema()
    other = CQLLatentConfig if schema is MCConfig else MCConfig
    own = {f.name for f in fields(schema)}
    assert set(composed.to_dict()) == own and {f.name for f in fields(other)} - own, "a config holds only its own fields"


def test_the_mc_default_is_the_best_known_critic_and_takes_the_tasks_frame() -> None:
    composed = compose("train_critic", ["critic=mc", "dataset=unused"]).critic
    assert composed.loss == "hl_gauss" and composed.chunk_frame is None
    cfg = with_task_frame(composed, task_frame("lift_cube"))
    assert (cfg.chunk_frame, cfg.object_block) == ("object", "cube_pos_camera")
    assert with_task_frame(composed, task_frame("fold_towel")).chunk_frame == "relative"
    assert with_task_frame(composed, task_frame("gym:Pendulum-v1")).chunk_frame == "absolute"
    explicit = with_task_frame(MCConfig(chunk_frame="relative"), task_frame("lift_cube"))
    assert explicit.chunk_frame == "relative", "a frame set on the critic wins over the task's"


def test_bad_critic_settings_fail_when_the_config_is_composed() -> None:
    with pytest.raises(Exception, match=r"Invalid value 'hl_guass', expected one of \[mse, hl_gauss\]"):
        compose("train_critic", ["critic=mc", "dataset=unused", "critic.loss=hl_guass"])
    with pytest.raises(ValueError, match=r"^unknown key 'critic.ensemble': did you mean 'critic.ensemble_size'\?$"):
        compose("train_critic", ["critic=mc", "dataset=unused", "critic.ensemble=3"])
    with pytest.raises(ValueError, match=r"^unknown key 'critic.ensemble_size'; the valid keys of critic are batch_size, "):
        compose("train_critic", ["critic=cql_latent", "dataset=unused", "critic.ensemble_size=3"])


def test_config_validation_messages() -> None:
    with pytest.raises(ValueError, match="name must be one of"):
        CriticConfig.from_dict({"name": "iql"})
    with pytest.raises(ValueError, match="chunk_frame"):
        MCConfig(chunk_frame="delta")
    with pytest.raises(ValueError, match="object_block"):
        MCConfig(chunk_frame="object")
    with pytest.raises(ValueError, match=r"unknown mc critic field\(s\) \['ensemble'\]"):
        CriticConfig.from_dict({"ensemble": 3})
    with pytest.raises(ValueError, match="gamma"):
        MCConfig(gamma=1.5)


def test_train_critic_types_a_mapping_through_its_variants_schema() -> None:
    td = make_gym_decisions(40)
    with pytest.raises(ValueError, match=r"^MCConfig: unknown key 'ensemble': did you mean 'ensemble_size'\?$"):
        train_critic({"name": "mc", "ensemble": 3}, td[:30], td[30:], progress=False)
    with pytest.raises(ValueError, match=r"^critic name must be one of \('mc', 'cql_latent'\), got 'iql'$"):
        train_critic({"name": "iql"}, td[:30], td[30:], progress=False)
    small = {"name": "mc", "hidden_sizes": [8], "epochs": 1, "ensemble_size": 2, "device": "cpu"}
    from_mapping, m_mapping = train_critic(small, td[:30], td[30:], progress=False)
    from_typed, m_typed = train_critic(
        MCConfig(**{k: v for k, v in small.items() if k != "name"}), td[:30], td[30:], progress=False
    )
    assert type(from_mapping.cfg) is MCConfig and from_mapping.cfg == from_typed.cfg  # the schema's defaults for the rest
    assert [h["train_loss"] for h in m_mapping["history"]] == [h["train_loss"] for h in m_typed["history"]]


def test_csv_logger_gets_per_epoch_scalars(tmp_path) -> None:
    from torchrl.record.loggers import CSVLogger

    logger = CSVLogger(exp_name="critic", log_dir=str(tmp_path))
    td = make_gym_decisions(200)
    cfg = MCConfig(hidden_sizes=[16], epochs=3, device="cpu", ensemble_size=2)
    train_critic(cfg, td[:150], td[150:], progress=True, logger=logger)
    files = {p.stem: p for p in tmp_path.rglob("*.csv")}
    assert {"train_loss", "val_loss", "val_spearman", "val_r2", "val_auroc"} <= set(files)
    rows = list(csv.reader(files["val_spearman"].open()))
    assert len(rows) == 3


def test_device_resolution() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            resolve_device("cuda")


def test_early_stopping_restores_the_best_stopping_set_epoch(smooth_split) -> None:
    from rl import keys
    from rl.critics.train_mc import stopping_held

    train, val = smooth_split
    cfg = MCConfig(
        hidden_sizes=[64, 64],
        lr=3e-3,
        batch_size=128,
        epochs=60,
        ensemble_size=2,
        seed=0,
        device="cpu",
        stop_fraction=0.2,
        patience=3,
    )
    critic, metrics = train_critic(cfg, train, val, progress=False, task="synthetic_reach")
    losses = [row["stop_loss"] for row in metrics["history"]]
    assert metrics["best_epoch"] == 1 + min(range(len(losses)), key=losses.__getitem__)
    assert len(losses) - metrics["best_epoch"] <= cfg.patience  # stopped within patience of the best
    # the stopping set is whole training episodes, disjoint from the rows fitted and from validation
    held = stopping_held(train[keys.EPISODE].reshape(-1), cfg.stop_fraction, cfg.seed)
    fit, stop = train[~held], train[held]
    fit_eps, stop_eps = set(fit[keys.EPISODE].tolist()), set(stop[keys.EPISODE].tolist())
    assert stop_eps and not (stop_eps & fit_eps) and not (stop_eps & set(val[keys.EPISODE].tolist()))
    # the returned critic carries the best epoch's weights: its stopping-set loss is the minimum
    x, y = critic.inputs(stop), stop[keys.RETURN_TO_GO].float().reshape(-1)
    with torch.no_grad():
        assert float(critic.loss(x, y)) == pytest.approx(min(losses), rel=1e-5)


def test_stop_fraction_zero_trains_every_epoch(smooth_split) -> None:
    train, val = smooth_split
    cfg = MCConfig(hidden_sizes=[32], epochs=3, ensemble_size=2, device="cpu", stop_fraction=0.0)
    _, metrics = train_critic(cfg, train, val, progress=False)
    assert metrics["epochs"] == 3 and metrics["best_epoch"] is None
    assert "stop_loss" not in metrics["history"][0]
