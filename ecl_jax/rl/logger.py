"""Metric logging: JSONL file, tensorboardX and a tqdm progress bar."""

from __future__ import annotations

import json
import math
import os
import time
from typing import Mapping, Optional

import tqdm

from ecl_jax.files import write_text


def cut_log(path: str, update: int) -> int:
    """Drops the rows of the JSONL log at ``path`` past ``update`` (logged after the checkpoint
    a run resumes from, or by another run) and any unreadable line (a write cut short);
    returns how many were dropped. The file is rewritten atomically, and only if needed."""
    if not os.path.exists(path):
        return 0
    kept, dropped = [], 0
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                keep = int(json.loads(line)["update"]) <= update
            except (ValueError, KeyError, TypeError):
                keep = False
            if keep:
                kept.append(line if line.endswith("\n") else line + "\n")
            else:
                dropped += 1
    if dropped:
        write_text(path, "".join(kept))
    return dropped


def load_metrics(workdir: str) -> list[dict]:
    """Rows of ``<workdir>/metrics.jsonl`` by update (the last row of a repeated update wins,
    as after a resume)."""
    path = os.path.join(os.fspath(workdir), "metrics.jsonl")
    by_update = {}
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if line.strip():
                try:
                    row = json.loads(line)
                    by_update[row["update"]] = row
                except (ValueError, KeyError, TypeError) as err:
                    raise ValueError(f"{path}, line {number}: not a row of metrics ({type(err).__name__}: "
                                     f"{err})") from None
    return [by_update[k] for k in sorted(by_update)]


class MetricLogger:
    """Writes one JSON object per logged update to ``<workdir>/metrics.jsonl``, scalars to
    tensorboardX under ``<workdir>/tb`` (x axis: environment steps) and shows a tqdm bar over
    updates with env steps/s.

    A run that resumes at ``initial_update`` (0: a fresh start) continues the file after
    dropping its rows past that update (:func:`cut_log`); tensorboard hides the events past
    ``initial_env_steps`` (``purge_step``). Only the main process should construct one with
    ``enabled=True``.
    """

    def __init__(self, workdir: str, total_updates: int, initial_update: int = 0, *,
                 initial_env_steps: int = 0, tensorboard: bool = True, progress_bar: bool = True,
                 enabled: bool = True):
        self.enabled = enabled
        self.jsonl = None
        self.writer = None
        self.bar = None
        if not enabled:
            return
        os.makedirs(workdir, exist_ok=True)
        path = os.path.join(workdir, "metrics.jsonl")
        dropped = cut_log(path, initial_update)
        if dropped:
            print(f"{path}: dropped {dropped} rows logged past update {initial_update} (after the last "
                  "checkpoint, or by another run)", flush=True)
        self.jsonl = open(path, "a", encoding="utf-8")
        if tensorboard:
            from tensorboardX import SummaryWriter
            self.writer = SummaryWriter(os.path.join(workdir, "tb"), purge_step=initial_env_steps + 1)
        self.bar = tqdm.tqdm(total=total_updates, initial=initial_update, unit="update",
                             disable=not progress_bar, dynamic_ncols=True)
        self._last_time = time.perf_counter()

    def log(self, update: int, env_steps: int, metrics: Mapping[str, float],
            steps_per_sec: Optional[float] = None) -> None:
        """Log scalar ``metrics`` of ``update`` (1-based count of updates done)."""
        if not self.enabled:
            return
        row = {"update": int(update), "env_steps": int(env_steps), "time": time.time()}
        if steps_per_sec is not None:
            row["perf/steps_per_sec"] = float(steps_per_sec)
        row.update({k: float(v) for k, v in metrics.items()})
        self.jsonl.write(json.dumps({k: (v if not isinstance(v, float) or math.isfinite(v)
                                         else str(v)) for k, v in row.items()}) + "\n")
        self.jsonl.flush()
        if self.writer is not None:
            for k, v in row.items():
                if k not in ("update", "env_steps", "time"):
                    self.writer.add_scalar(k, v, env_steps)
        postfix = {}
        if steps_per_sec is not None:
            postfix["steps/s"] = f"{steps_per_sec:,.0f}"
        if "episode/return" in row:
            postfix["return"] = f"{row['episode/return']:.3f}"
        self.bar.set_postfix(postfix, refresh=False)

    def advance(self, n: int = 1) -> None:
        if self.enabled:
            self.bar.update(n)

    def close(self) -> None:
        if not self.enabled:
            return
        self.bar.close()
        self.jsonl.close()
        if self.writer is not None:
            self.writer.close()
