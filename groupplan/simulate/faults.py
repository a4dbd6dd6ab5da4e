"""Faults and non-ideal conditions of a closed-loop run."""

from dataclasses import dataclass

import numpy as np

from .._validate import as_positive
from ..errors import InputError

__all__ = ["Faults"]


@dataclass(frozen=True)
class Faults:
    """Faults and non-ideal conditions of a closed-loop run (each off by default).

    Attributes
    ----------
    broadcast_noise : float
        Standard deviation of zero-mean Gaussian noise added to every entry of the broadcast g
        (group-vector units: length for mu, length^2 for the covariance entries).
    delay : int
        The broadcast computed at period k reaches the robots at period k + delay.
    predict : bool
        With a delay, the robots (which hold the behaviour, e.g. the plan, and a clock) predict
        the delayed g to their own time along its broadcast velocity and evaluate the behaviour
        there: the plan's feed-forward is current and only the measurement is late (default).
        False: the delayed command is applied as received, a step late at every change of the
        plan's velocity (measured: 5.5 cm outside the obstacles of obstacle_field at 3 periods).
    stuck : sequence of int
        Robots that ignore every command (u = 0); they still count in g.
    stuck_at : float
        Time from which the stuck robots ignore commands (default 0).
    dropouts : sequence of (float, sequence of int)
        ``(time, robots)``: these robots stop reporting and leave at the first control instant
        >= time (they stop where they are); g is then computed over the others.
    initial_offset : (d,) array_like or None
        Added to every initial position (a displacement of mu from the reference).
    initial_scale : float
        Initial deviations from the mean are multiplied by this (a displacement of Sigma).
    seed : int
        Seed of the noise generator.
    """

    broadcast_noise: float = 0.0
    delay: int = 0
    predict: bool = True
    stuck: tuple = ()
    stuck_at: float = 0.0
    dropouts: tuple = ()
    initial_offset: object = None
    initial_scale: float = 1.0
    seed: int = 0

    @property
    def any(self):
        """Whether any fault is on."""
        return bool(self.broadcast_noise or self.delay or len(self.stuck) or len(self.dropouts)
                    or self.initial_offset is not None or self.initial_scale != 1.0)

    def check_times(self, T, *, names=None):
        """Refuse a fault that starts at or after the run's end T (it would never happen, and
        the run would pass as a clean one). ``names``: what to call ``stuck_at`` and a dropout's
        time in the message (the command line's flags; default the fields)."""
        names = names or {"stuck_at": "faults.stuck_at", "dropouts": "faults.dropouts[{k}] time"}
        late = ([(names["stuck_at"], self.stuck_at)] if len(self.stuck) else []) + \
            [(names["dropouts"].format(k=k), entry[0]) for k, entry in enumerate(self.dropouts)
             if isinstance(entry, (list, tuple)) and len(entry) == 2]
        for name, when in late:
            if isinstance(when, (int, float, np.integer, np.floating)) and not isinstance(when, bool) and when >= T:
                raise InputError(f"{name}: {when:g} s is at or after the end of the run (T = {T:g} s)")

    def __post_init__(self):
        self._check_fields()

    def _check_fields(self):
        """Every field that can be checked without the robots (at construction, not at first use)."""
        as_positive(self.broadcast_noise, "faults.broadcast_noise", allow_zero=True)
        if isinstance(self.delay, bool) or not isinstance(self.delay, (int, np.integer)) or self.delay < 0:
            raise InputError(f"faults.delay must be a whole number of control periods >= 0; got {self.delay!r}")
        if not isinstance(self.predict, (bool, np.bool_)):
            raise InputError(f"faults.predict must be true or false; got {self.predict!r}")
        as_positive(self.initial_scale, "faults.initial_scale")
        as_positive(self.stuck_at, "faults.stuck_at", allow_zero=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InputError(f"faults.seed must be a whole number >= 0; got {self.seed!r}")
        for name in ("stuck", "dropouts"):
            if not isinstance(getattr(self, name), (list, tuple, range, np.ndarray)):
                raise InputError(f"faults.{name} must be a sequence; got {getattr(self, name)!r}")
        if self.initial_offset is not None:
            off = np.asarray(self.initial_offset)
            if off.dtype.kind not in "iuf" or off.ndim != 1 or not np.isfinite(off).all():
                raise InputError(f"faults.initial_offset must be a finite vector; got {self.initial_offset!r}")

    def checked(self, n_robots, d):
        """``(stuck mask (N,), dropouts [(time, ids)] sorted)``, validating every field."""
        self._check_fields()
        stuck = np.zeros(n_robots, bool)
        stuck[_robots(self.stuck, "faults.stuck", n_robots)] = True
        drops = []
        for k, entry in enumerate(self.dropouts):
            try:
                time, ids = entry
            except (TypeError, ValueError) as exc:
                raise InputError(f"faults.dropouts[{k}] must be (time, robot indices); got {entry!r}") from exc
            drops.append((as_positive(time, f"faults.dropouts[{k}] time", allow_zero=True),
                          _robots(ids, f"faults.dropouts[{k}] robots", n_robots)))
        if self.initial_offset is not None:
            off = np.asarray(self.initial_offset)
            if off.dtype.kind not in "iuf" or off.shape != (d,) or not np.isfinite(off).all():
                raise InputError(f"faults.initial_offset must be a finite vector of length {d}; got {self.initial_offset!r}")
        return stuck, sorted(drops, key=lambda x: x[0])

    def apply_initial(self, q):
        """Initial positions after the initial offset and scale."""
        q = np.array(q, dtype=float)
        if self.initial_offset is not None:
            q += np.asarray(self.initial_offset, dtype=float)
        if self.initial_scale != 1.0:
            mu0 = q.mean(axis=0)
            q = mu0 + self.initial_scale * (q - mu0)
        return q

    def to_dict(self):
        return {"broadcast_noise": float(self.broadcast_noise), "delay": int(self.delay), "predict": bool(self.predict),
                "stuck": [int(i) for i in self.stuck], "stuck_at": float(self.stuck_at),
                "dropouts": [[float(t), [int(i) for i in ids]] for t, ids in self.dropouts],
                "initial_offset": None if self.initial_offset is None else list(map(float, self.initial_offset)),
                "initial_scale": float(self.initial_scale), "seed": int(self.seed)}

    @classmethod
    def from_dict(cls, data):
        return cls(broadcast_noise=data["broadcast_noise"], delay=data["delay"], predict=data.get("predict", True),
                   stuck=tuple(data["stuck"]),
                   stuck_at=data.get("stuck_at", 0.0),
                   dropouts=tuple((t, tuple(ids)) for t, ids in data["dropouts"]),
                   initial_offset=data["initial_offset"], initial_scale=data["initial_scale"], seed=data["seed"])


def _robots(ids, what, n_robots):
    arr = np.asarray(ids)
    if arr.size and (arr.dtype.kind not in "iu" or arr.ndim != 1):
        raise InputError(f"{what} must be a sequence of robot indices (whole numbers); got {ids!r}")
    ids = arr.astype(int) if arr.size else np.zeros(0, int)
    if ids.size and (ids.min() < 0 or ids.max() >= n_robots):
        raise InputError(f"{what} must be robot indices in [0, {n_robots - 1}]; got {ids.tolist()}")
    if np.unique(ids).size != ids.size:
        raise InputError(f"{what} names a robot more than once: {ids.tolist()[:20]}")
    return ids
