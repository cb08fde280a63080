"""Typed, batched units of work: SVO-estimation windows and prediction clips.

Both containers hold float64 torch tensors with explicit shapes and units, in the
canonical road frame (x longitudinal toward the direction of travel, y lateral, positive
to the driver's left; metres, seconds). Both slice along their first axis
(``windows[i:j]``, ``windows[[0, 3]]``, boolean masks), and both are saved to and read
from one ``.npz`` format without pickles (:meth:`Windows.save` / :meth:`Windows.load`,
:meth:`Clips.save` / :meth:`Clips.load`).

The ``.npz`` format (version 1): one array per batched field, named as the field (tensors
and numpy arrays with their dtype; string arrays as numpy unicode), plus ``__header__``, a
0-d unicode array holding JSON: ``{"format": "svo_infer.container", "version": 1,
"container": "Windows" | "Clips", "fields": {name: {"kind": "tensor" | "array", "dtype":
..., "object": bool}}, "scalars": {"dt": ..., "report": {...}}}``. String arrays stored from
``dtype=object`` are restored as ``object`` (``"object": true``). Read with
``np.load(path, allow_pickle=False)``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd
import torch

from svo_infer.data.files import atomic_write

__all__ = ["Windows", "Clips", "STATE_LAYOUT", "ACTION_LAYOUT", "CLIP_STATE_LAYOUT", "NPZ_VERSION"]

STATE_LAYOUT = "x,y,vx,vy"  # [m, m, m/s, m/s]
ACTION_LAYOUT = "ax,ay"  # [m/s^2, m/s^2]
CLIP_STATE_LAYOUT = "x,y,vx,vy,ax,ay"  # [m, m, m/s, m/s, m/s^2, m/s^2]

NPZ_FORMAT = "svo_infer.container"  # the ``format`` of an ``.npz`` header
NPZ_VERSION = 1  # the ``version`` written; files of a later version are refused
_HEADER = "__header__"


def _index(value, idx):
    if isinstance(value, torch.Tensor):
        if isinstance(idx, np.ndarray):
            idx = torch.as_tensor(idx)
        return value[idx]
    if isinstance(value, np.ndarray):
        if isinstance(idx, torch.Tensor):
            idx = idx.cpu().numpy()
        return value[idx]
    return value


def _normalise_index(idx, n):
    if isinstance(idx, (int, np.integer)):
        if not -n <= idx < n:
            raise IndexError(f"index {idx} out of range for {n} items")
        return slice(idx % n, idx % n + 1)
    return idx


class _Batched:
    """Shared slicing and metadata helpers; subclasses are dataclasses."""

    _meta_fields: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self._length())

    def _length(self) -> int:  # pragma: no cover - overridden
        raise NotImplementedError

    def __getitem__(self, idx):
        idx = _normalise_index(idx, len(self))
        kwargs = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kwargs[f.name] = _index(v, idx) if f.metadata.get("batched", True) else v
        return type(self)(**kwargs)

    @property
    def meta(self) -> pd.DataFrame:
        """One row per item: the identifying metadata (recording, ids, frames, times)."""
        return pd.DataFrame({k: np.asarray(getattr(self, k)) for k in self._meta_fields})

    @classmethod
    def concat(cls, items):
        """Concatenate containers of the same type along the first axis."""
        items = list(items)
        if not items:
            raise ValueError(f"{cls.__name__}.concat needs at least one item")
        kwargs = {}
        for f in fields(cls):
            vals = [getattr(it, f.name) for it in items]
            if not f.metadata.get("batched", True):
                kwargs[f.name] = vals[0] if f.name != "report" else _merge_reports(vals)
            elif isinstance(vals[0], torch.Tensor):
                kwargs[f.name] = _cat_padded(vals)
            else:
                kwargs[f.name] = np.concatenate([np.asarray(v) for v in vals])
        return cls(**kwargs)

    # ------------------------------------------------------------------ .npz I/O
    def save(self, path, compress: bool = False) -> None:
        """Write to an ``.npz`` file (the format in the module docstring; no pickles).

        Parameters
        ----------
        path : str or PathLike
            Target file, written as given (no suffix added) and atomically
            (:func:`svo_infer.data.files.atomic_write`).
        compress : bool, default False
            ``np.savez_compressed`` instead of ``np.savez`` (smaller, slower; read the same).
        """
        name = type(self).__name__
        arrays, meta, scalars = {}, {}, {}
        for f in fields(self):
            v = getattr(self, f.name)
            if not f.metadata.get("batched", True):
                scalars[f.name] = _json_value(v)
                continue
            if isinstance(v, torch.Tensor):
                a, kind = v.detach().cpu().numpy(), "tensor"
            else:
                a, kind = np.asarray(v), "array"
            is_object = a.dtype == object
            if is_object:
                bad = [x for x in a.ravel() if not isinstance(x, str)]
                if bad:
                    raise TypeError(
                        f"{name}.save: {f.name} holds non-string objects (e.g. {bad[0]!r} of "
                        f"type {type(bad[0]).__name__}); only numbers and strings can be saved"
                    )
                a = a.astype(str)
            arrays[f.name] = a
            meta[f.name] = {"kind": kind, "dtype": a.dtype.str, "object": bool(is_object)}
        header = {
            "format": NPZ_FORMAT,
            "version": NPZ_VERSION,
            "container": name,
            "fields": meta,
            "scalars": scalars,
        }
        arrays[_HEADER] = np.array(json.dumps(header))
        savez = np.savez_compressed if compress else np.savez

        def write(tmp):
            with open(tmp, "wb") as fh:  # a file object: no ".npz" appended to the name
                savez(fh, **arrays)

        atomic_write(path, write)

    @classmethod
    def load(cls, path):
        """Read a file written by :meth:`save` (``allow_pickle=False``).

        Every field comes back with its dtype, ``dt`` and ``report`` included. Raises
        ``ValueError`` naming the file when it is not such a file, holds another container
        (a ``Windows`` file read as ``Clips``), is of a later format version, or misses a
        field.
        """
        name = cls.__name__
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not a {name} .npz file ({type(e).__name__}: {e})") from e
        if not hasattr(z, "files"):  # a bare .npy array
            raise ValueError(f"{path}: a single .npy array, not a {name} .npz file")
        with z:
            if _HEADER not in z.files:
                raise ValueError(
                    f"{path}: not a {name} .npz file written by {name}.save "
                    f"(no {_HEADER!r} array; found {sorted(z.files)[:8]})"
                )
            header = json.loads(str(z[_HEADER]))
            if header.get("format") != NPZ_FORMAT:
                raise ValueError(
                    f"{path}: format {header.get('format')!r}, expected {NPZ_FORMAT!r}"
                )
            if int(header.get("version", 0)) > NPZ_VERSION:
                raise ValueError(
                    f"{path}: format version {header.get('version')} is newer than "
                    f"this svo_infer reads ({NPZ_VERSION}); upgrade svo_infer"
                )
            if header.get("container") != name:
                raise ValueError(f"{path}: holds {header.get('container')}, expected {name}")
            batched = [f for f in fields(cls) if f.metadata.get("batched", True)]
            missing = [f.name for f in batched if f.name not in z.files]
            if missing:
                raise ValueError(f"{path}: {name} file misses arrays {missing}")
            kwargs = {}
            for f in batched:
                a, m = z[f.name], header["fields"].get(f.name, {})
                if m.get("object"):
                    a = a.astype(object)
                kwargs[f.name] = torch.from_numpy(a) if m.get("kind", "tensor") == "tensor" else a
            for f in fields(cls):
                if not f.metadata.get("batched", True) and f.name in header.get("scalars", {}):
                    kwargs[f.name] = header["scalars"][f.name]
        if "dt" in kwargs:
            kwargs["dt"] = float(kwargs["dt"])
        return cls(**kwargs)


def _json_value(v):
    """A JSON-able copy of a scalar field (numbers, strings, dicts, lists; numpy → Python)."""
    if isinstance(v, dict):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if isinstance(v, (np.generic, np.ndarray)):
        return v.tolist()
    if isinstance(v, torch.Tensor):
        return v.tolist()
    if v is None or isinstance(v, (str, int, float, bool)):
        return v
    raise TypeError(f"cannot save {type(v).__name__} {v!r} in an .npz header")


def _merge_reports(reports):
    out: dict = {}
    for r in reports:
        for k, v in r.items():
            out[k] = out.get(k, 0) + v if isinstance(v, (int, float)) else v
    return out


def _cat_padded(tensors):
    """Concatenate along dim 0, zero/False-padding the neighbour axis (dim 1) if it differs."""
    if tensors[0].dim() >= 2 and len({t.shape[1] for t in tensors}) > 1:
        k = max(t.shape[1] for t in tensors)
        padded = []
        for t in tensors:
            pad_shape = (t.shape[0], k - t.shape[1], *t.shape[2:])
            padded.append(torch.cat([t, t.new_zeros(pad_shape)], dim=1))
        tensors = padded
    return torch.cat(tensors, dim=0)


def _batched(**kw):
    from dataclasses import field

    return field(metadata={"batched": True}, **kw)


def _scalar(**kw):
    from dataclasses import field

    return field(metadata={"batched": False}, **kw)


@dataclass
class Windows(_Batched):
    """N SVO-estimation windows of H frames each (default H = 15 at dt = 0.2 s).

    Attributes
    ----------
    states : (N, H, 4) float64
        The vehicle's smoothed states ``x, y, vx, vy`` [m, m, m/s, m/s] at the window frames.
    actions : (N, H-1, 2) float64
        Action sequence ``ax, ay`` [m/s^2] of the double integrator recovered from the
        states (:func:`svo_infer.data.dynamics.recover_actions`); ``u`` has d = 2 (H - 1) entries.
    initial_accel : (N, 2) float64
        The action before the window [m/s^2] (over the frame interval that ends at the first
        frame; see :func:`svo_infer.data.windows.windows`), for the jerk term.
    neighbours : (N, K, H, 4) float64
        States of up to K neighbouring vehicles over the window, held at their observed values;
        zero where absent.
    neighbour_mask : (N, K, H) bool
        True where neighbour k is observed at that frame.
    neighbour_size : (N, K, 2) float64
        Neighbours' ``length, width`` [m]; zero for empty slots.
    ego_size : (N, 2) float64
        The vehicle's ``length, width`` [m].
    desired_speed : (N,) float64
        Desired speed [m/s] used by the speed-tracking reward (see :func:`windows`).
    residual : (N,) float64
        RMS position residual [m] of the action reconstruction.
    recording, vehicle_id, start_frame, end_frame, t_end : (N,) numpy arrays
        Where each window comes from: recording name, vehicle id, first and last frame
        numbers (original file numbering) and the end time [s].
    dt : float
        Time step [s] (0.2 s at 5 Hz).
    report : dict
        What the builder dropped or truncated, by reason (counts); not sliced.
    """

    states: torch.Tensor = _batched()
    actions: torch.Tensor = _batched()
    initial_accel: torch.Tensor = _batched()
    neighbours: torch.Tensor = _batched()
    neighbour_mask: torch.Tensor = _batched()
    neighbour_size: torch.Tensor = _batched()
    ego_size: torch.Tensor = _batched()
    desired_speed: torch.Tensor = _batched()
    residual: torch.Tensor = _batched()
    recording: np.ndarray = _batched()
    vehicle_id: np.ndarray = _batched()
    start_frame: np.ndarray = _batched()
    end_frame: np.ndarray = _batched()
    t_end: np.ndarray = _batched()
    dt: float = _scalar(default=0.2)
    report: dict = _scalar(default_factory=dict)

    _meta_fields = ("recording", "vehicle_id", "start_frame", "end_frame", "t_end")

    def __post_init__(self):
        n, h = self.states.shape[:2]
        self._check("states", (n, h, 4))
        self._check("actions", (n, h - 1, 2))
        self._check("initial_accel", (n, 2))
        k = self.neighbours.shape[1] if self.neighbours.dim() == 4 else -1
        self._check("neighbours", (n, k, h, 4))
        self._check("neighbour_mask", (n, k, h))
        self._check("neighbour_size", (n, k, 2))
        self._check("ego_size", (n, 2))
        self._check("desired_speed", (n,))
        self._check("residual", (n,))
        for name in self._meta_fields:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n,):
                raise ValueError(f"Windows.{name}: expected shape ({n},), found {arr.shape}")
            setattr(self, name, arr)
        self.neighbour_mask = self.neighbour_mask.bool()

    def _check(self, name, shape):
        t = getattr(self, name)
        if not isinstance(t, torch.Tensor):
            t = torch.as_tensor(np.asarray(t))
            setattr(self, name, t)
        if tuple(t.shape) != tuple(shape):
            raise ValueError(
                f"Windows.{name}: expected shape {tuple(shape)}, found {tuple(t.shape)}"
            )

    def _length(self):
        return self.states.shape[0]

    @property
    def horizon(self) -> int:
        """H, the number of frames per window."""
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        """d = 2 (H - 1), the length of the flattened action vector u."""
        return 2 * (self.horizon - 1)

    def flat_actions(self) -> torch.Tensor:
        """Actions flattened time-major: (N, d) with u = [ax_0, ay_0, ax_1, ay_1, ...]."""
        return self.actions.reshape(len(self), -1)

    def ids(self) -> list[str]:
        """Human-readable window labels: ``recording/vehicle@start-end``."""
        return [
            f"{r}/{v}@{a}-{b}"
            for r, v, a, b in zip(
                self.recording, self.vehicle_id, self.start_frame, self.end_frame, strict=True
            )
        ]


@dataclass
class Clips(_Batched):
    """N prediction clips: a target vehicle's history and future plus an ego vehicle's plan.

    Th history frames and Tf future frames at dt = 0.2 s (default 15 + 25 = 8 s).

    Attributes
    ----------
    target_history : (N, Th, 6) float64
        Target states ``x, y, vx, vy, ax, ay`` [m, m/s, m/s^2] over the history.
    target_future : (N, Tf, 2) float64
        Target positions ``x, y`` [m] over the future (the ground truth).
    ego_history : (N, Th, 6) float64
        Ego (the planning vehicle) states over the history.
    ego_future : (N, Tf, 2) float64
        Ego's observed future positions, used as its plan.
    neighbour_history : (N, K, Th, 6) float64
        Other neighbours of the target over the history; zero where absent.
    neighbour_mask : (N, K, Th) bool
        True where neighbour k is observed at that frame.
    recording, target_id, ego_id, start_frame, t0 : (N,) numpy arrays
        Source recording, vehicle ids, first frame number, and the time [s] of the last
        history frame (the prediction origin).
    dt : float
        Time step [s].
    report : dict
        What the builder dropped or truncated, by reason (counts); not sliced.
    """

    target_history: torch.Tensor = _batched()
    target_future: torch.Tensor = _batched()
    ego_history: torch.Tensor = _batched()
    ego_future: torch.Tensor = _batched()
    neighbour_history: torch.Tensor = _batched()
    neighbour_mask: torch.Tensor = _batched()
    recording: np.ndarray = _batched()
    target_id: np.ndarray = _batched()
    ego_id: np.ndarray = _batched()
    start_frame: np.ndarray = _batched()
    t0: np.ndarray = _batched()
    dt: float = _scalar(default=0.2)
    report: dict = _scalar(default_factory=dict)

    _meta_fields = ("recording", "target_id", "ego_id", "start_frame", "t0")

    def __post_init__(self):
        n, th = self.target_history.shape[:2]
        tf = self.target_future.shape[1]
        expected = {
            "target_history": (n, th, 6),
            "target_future": (n, tf, 2),
            "ego_history": (n, th, 6),
            "ego_future": (n, tf, 2),
        }
        for name, shape in expected.items():
            t = getattr(self, name)
            if tuple(t.shape) != shape:
                raise ValueError(f"Clips.{name}: expected shape {shape}, found {tuple(t.shape)}")
        k = self.neighbour_history.shape[1]
        if tuple(self.neighbour_history.shape) != (n, k, th, 6):
            raise ValueError(
                f"Clips.neighbour_history: expected shape ({n}, K, {th}, 6), "
                f"found {tuple(self.neighbour_history.shape)}"
            )
        if tuple(self.neighbour_mask.shape) != (n, k, th):
            raise ValueError(
                f"Clips.neighbour_mask: expected shape ({n}, {k}, {th}), "
                f"found {tuple(self.neighbour_mask.shape)}"
            )
        self.neighbour_mask = self.neighbour_mask.bool()
        for name in self._meta_fields:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n,):
                raise ValueError(f"Clips.{name}: expected shape ({n},), found {arr.shape}")
            setattr(self, name, arr)

    def _length(self):
        return self.target_history.shape[0]

    @property
    def history_len(self) -> int:
        return int(self.target_history.shape[1])

    @property
    def future_len(self) -> int:
        return int(self.target_future.shape[1])

    def positions_of(self, subset: Clips) -> np.ndarray:
        """(n,) positions in these clips of a subset's clips (e.g. a part of
        :func:`svo_infer.data.split`), matched on (recording, target_id, start_frame); a clip of
        ``subset`` that is not here raises KeyError."""
        key = {(str(r), int(v), int(f)): i
               for i, (r, v, f) in enumerate(zip(self.recording, self.target_id, self.start_frame, strict=True))}
        return np.array([key[(str(r), int(v), int(f))]
                         for r, v, f in zip(subset.recording, subset.target_id, subset.start_frame, strict=True)],
                        dtype=np.int64)
