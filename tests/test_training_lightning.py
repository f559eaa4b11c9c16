"""AgentLightningModule: NAVSIM's scalar-loss behaviour, named loss parts, optimizer dicts, callbacks."""
from __future__ import annotations

import csv

import pytest
import pytorch_lightning as pl
import torch
from torch.utils.data import DataLoader

from navsim_ext.training.lightning_module import AgentLightningModule, split_loss


class ToyAgent(torch.nn.Module):
    """Linear 'planner' whose compute_loss style is selectable: scalar, dict, or scalar + exposed parts."""

    def __init__(self, style="scalar", with_scheduler=False):
        super().__init__()
        self.linear = torch.nn.Linear(2, 2)
        self.style, self.with_scheduler = style, with_scheduler
        self.last_loss_parts = None
        self.forward_calls = 0

    def forward(self, features):
        self.forward_calls += 1
        return {"trajectory": self.linear(features["x"])}

    def compute_loss(self, features, targets, predictions):
        l1 = torch.nn.functional.l1_loss(predictions["trajectory"], targets["y"])
        l2 = torch.nn.functional.mse_loss(predictions["trajectory"], targets["y"])
        if self.style == "dict":
            return {"loss": l1 + l2, "l1": l1, "l2": l2, "not_scalar": predictions["trajectory"]}
        if self.style == "exposed":
            self.last_loss_parts = {"l1": l1, "l2": l2}
        return l1 + l2

    def get_optimizers(self):
        optimizer = torch.optim.SGD(self.parameters(), lr=0.1)
        if not self.with_scheduler:
            return optimizer
        return {"optimizer": optimizer, "lr_scheduler": torch.optim.lr_scheduler.StepLR(optimizer, step_size=1, gamma=0.5)}


class ToyData(torch.utils.data.Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, idx):
        x = torch.tensor([idx / 8.0, 1.0])
        return {"x": x}, {"y": 2.0 * x}


class RecordingCallback(pl.Callback):
    def __init__(self):
        self.epochs_ended = 0

    def on_train_epoch_end(self, trainer, pl_module):
        self.epochs_ended += 1


def _fit(agent, tmp_path, epochs=2, callbacks=()):
    from pytorch_lightning.loggers import CSVLogger

    module = AgentLightningModule(agent)
    trainer = pl.Trainer(
        max_epochs=epochs, accelerator="cpu", devices=1, logger=CSVLogger(str(tmp_path), name="csv", version=""),
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False, log_every_n_steps=1,
        callbacks=list(callbacks),
    )
    loader = DataLoader(ToyData(), batch_size=4)
    trainer.fit(module, train_dataloaders=loader, val_dataloaders=loader)
    with open(tmp_path / "csv" / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    return trainer, rows


def _column(rows, name):
    return [float(row[name]) for row in rows if row.get(name)]


def test_scalar_loss_logged_as_navsim_does(tmp_path):
    trainer, rows = _fit(ToyAgent("scalar"), tmp_path)
    train_epoch, val_epoch = _column(rows, "train/loss_epoch"), _column(rows, "val/loss_epoch")
    assert len(train_epoch) == 2 and len(val_epoch) == 2
    assert train_epoch[1] < train_epoch[0]  # SGD on a linear target really optimises
    assert "train/l1_epoch" not in rows[0]


@pytest.mark.parametrize("style", ["dict", "exposed"])
def test_named_loss_parts_logged(tmp_path, style):
    agent = ToyAgent(style)
    trainer, rows = _fit(agent, tmp_path, epochs=1)
    for prefix in ("train", "val"):
        total = _column(rows, f"{prefix}/loss_epoch")
        l1, l2 = _column(rows, f"{prefix}/l1_epoch"), _column(rows, f"{prefix}/l2_epoch")
        assert len(total) == len(l1) == len(l2) == 1
        assert total[0] == pytest.approx(l1[0] + l2[0], rel=1e-5)
    assert not any(key.startswith("train/not_scalar") for key in rows[0])  # non-scalar entries skipped
    assert agent.last_loss_parts is None  # consumed, never re-logged


def test_optimizer_dict_with_scheduler_and_agent_callbacks(tmp_path):
    agent, callback = ToyAgent(with_scheduler=True), RecordingCallback()
    trainer, _ = _fit(agent, tmp_path, epochs=2, callbacks=[callback])
    assert callback.epochs_ended == 2
    assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(0.1 * 0.5 ** 2)


def test_state_dict_keys_have_navsim_prefix():
    keys = list(AgentLightningModule(ToyAgent()).state_dict())
    assert keys and all(key.startswith("agent.") for key in keys)


def test_split_loss_errors():
    agent = ToyAgent()
    with pytest.raises(KeyError, match="'loss'"):
        split_loss({"l1": torch.tensor(1.0)}, agent)
    with pytest.raises(TypeError, match="scalar"):
        split_loss(torch.ones(3), agent)
    loss, parts = split_loss({"loss": torch.tensor([2.0]), "a": 1.0}, agent)
    assert loss.shape == () and parts == {"a": 1.0}
