"""The one weights file format: `critter weights pull`, `push`, `replay` and `trial` share it.

A NumPy .npz archive (no pickles) with
- `meta`: JSON: format "critter-weights", version, the experiment (configuration hash, learner
  configurations, sensor ranges), the fixed-point formats of θ and w as (integer bits,
  fraction bits), and where the weights came from (robot, replay and at which decision);
- `theta`, `w`: int32 arrays, learners × weights, the raw fixed-point words.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from critter.errors import CritterError
from critter.experiment import Experiment

WEIGHTS_FORMAT = "critter-weights"
WEIGHTS_VERSION = 1


def weights_crc(theta: np.ndarray, w: np.ndarray) -> int:
    """One learner's weights CRC as the robot's LearnerStatus reports it: CRC-32 of θ's then
    w's raw words, little-endian int32."""
    return zlib.crc32(theta.astype("<i4").tobytes() + w.astype("<i4").tobytes())


def q_formats() -> dict[str, list[int]]:
    import critter_learn as cl

    return {"theta": list(cl.FORMATS["theta"]), "w": list(cl.FORMATS["w"])}


@dataclass
class Weights:
    experiment: Experiment
    theta: np.ndarray  # int32, learners × n
    w: np.ndarray  # int32, learners × n
    source: dict = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        meta = {
            "format": WEIGHTS_FORMAT,
            "version": WEIGHTS_VERSION,
            "experiment": self.experiment.to_json(),
            "q_formats": q_formats(),
            "source": self.source,
        }
        with open(path, "wb") as f:
            np.savez(
                f,
                meta=np.array(json.dumps(meta, sort_keys=True)),
                theta=self.theta.astype("<i4"),
                w=self.w.astype("<i4"),
            )

    @classmethod
    def load(cls, path: str | Path) -> Weights:
        path = Path(path)
        if path.is_dir():
            raise CritterError(f"{path} is a directory: give a weights file (critter weights pull)")
        if not path.is_file():
            raise CritterError(
                f"weights file {path} does not exist: `critter weights pull` makes one"
            )
        not_weights = (
            f"{path} is not a critter weights file (the .npz that `critter weights pull` or "
            "`critter replay --out` writes)"
        )
        try:
            loaded = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            # numpy's advice for a pickle (load it with allow_pickle) is not the fix here.
            why = "it is not a NumPy archive of arrays" if "allow_pickle" in str(e) else str(e)
            raise CritterError(f"{not_weights}: {why}") from None
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise CritterError(f"{not_weights}: it holds one bare array")
        try:
            with loaded as z:
                meta = json.loads(str(z["meta"]))
                theta, w = z["theta"], z["w"]
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise CritterError(f"{not_weights}: {e}") from None
        if not isinstance(meta, dict):
            raise CritterError(f"{not_weights}: its record is not a JSON object")
        if meta.get("format") != WEIGHTS_FORMAT or meta.get("version") != WEIGHTS_VERSION:
            raise CritterError(f"{path} is not a version-{WEIGHTS_VERSION} critter weights file")
        if meta.get("q_formats") != q_formats():
            raise CritterError(
                f"{path} holds weights in Q-formats {meta.get('q_formats')}, this learner core "
                f"uses {q_formats()}: convert them or use the matching critter version"
            )
        if (
            theta.dtype != np.int32
            or w.dtype != np.int32
            or theta.shape != w.shape
            or theta.ndim != 2
        ):
            raise CritterError(f"{path}: theta and w must be int32 arrays of one shape")
        experiment = Experiment.from_json(meta.get("experiment"))
        if experiment.learners:
            # The thesis bank: a row per learner, a weight per feature of its tile coder.
            from critter.experiment import tile_coder

            coder = tile_coder(experiment)
            shape = (len(experiment.learners), coder.n_state_features * coder.n_actions)
            if theta.shape != shape:
                raise CritterError(
                    f"{path} is damaged: its weights are {theta.shape[0]} x {theta.shape[1]}, "
                    f"its experiment's bank {shape[0]} learners x {shape[1]} features; pull "
                    "them again"
                )
        return cls(experiment, theta, w, meta.get("source", {}))

    def theta_f64(self) -> np.ndarray:
        return self.theta / 2.0 ** q_formats()["theta"][1]

    def w_f64(self) -> np.ndarray:
        return self.w / 2.0 ** q_formats()["w"][1]
