"""A train.controller run read back for measurements (not a test): its component, its training config, and the
trainer's own held-out rows (train/controller_eval.eval_sets: every window of the held-out clips, sparse-trajectory
waypoints, the run's cached caption features) with the clip id of each row."""

import dataclasses
import json

import numpy as np

from t2mjax.persistence import components
from train import controller_config, controller_eval, data, holdout
from train.controller_captions import CACHE, CaptionTable


@dataclasses.dataclass(frozen=True)
class HeldOutRun:
    component: components.Component
    tcfg: controller_config.TrainConfig
    dataset: object  # the run's dataset view (holdout.open_dataset)
    rows: dict  # eval_sets' "held_out" rows
    clips: list  # the clip id of each row

    @property
    def window(self):
        return self.tcfg.window


def load(run_dir, dataset_dir):
    component = components.load(f"{run_dir}/controller", kind="controller")
    with open(f"{run_dir}/config.json") as handle:
        config = json.load(handle)
    tcfg = controller_config.TrainConfig.from_dict(config["train"])
    with np.load(f"{run_dir}/{CACHE}", allow_pickle=False) as cached:
        table = CaptionTable(str(cached["kind"]), list(cached["texts"]), cached["features"])
    dataset, _ = holdout.open_dataset(dataset_dir)
    rows = controller_eval.eval_sets(tcfg, table, config["seed"], dataset, holdout.HELD_OUT)["held_out"]
    clips = data.fixed_windows(dataset, holdout.HELD_OUT, tcfg.window, tcfg.real_stride)["clip"]
    return HeldOutRun(component, tcfg, dataset, rows, clips)
