"""Link models: which links of W are up at a time slot.

Every decision is a pure function of (seed, unordered link {i, j}, slot), computed from a
counter-based hash (splitmix64), so the two ends of a link agree on its state without talking
and W(t) stays symmetric; any process can evaluate any slot without a history.

- Bernoulli loss: a link is down in a slot with probability ``loss_p``, independently.
- Bursty loss (Gilbert-Elliott): a two-state Markov chain per link (good -> bad with
  ``p_good_bad``, bad -> good with ``p_bad_good`` per slot; a slot is lost with probability
  ``loss_good`` / ``loss_bad`` in each state). So that the state at a slot is computable without
  the whole history, time is cut into renewal blocks of ``block_slots``: the chain starts each
  block in a state drawn from its stationary distribution and runs to the slot from the block's
  start (at most ``block_slots - 1`` transitions). Within a block bursts have the model's
  geometric lengths; only the correlation across a block boundary is lost.
- Assumption 1 schedule: time is cut into intervals of ``interval_slots`` (T) slots; in each
  interval each link fails once, for a run of 0..``kappa_slots`` slots (length and start drawn
  uniformly), so it is up for at least T - kappa slots of every interval and the union graph of
  every interval is W itself (jointly connected when W is connected). The paper's Section IV-B
  uses T = 4, kappa <= 2.
- Range: with ``range_m`` set, a link longer than that is down.

All active models must let a link through for it to be up. ``delay_s`` is carried for the
transport (the bus delays delivery by it); the lock-step simulator does not model delay.
Node ids passed to ``links_up`` are UAV ids (the simulator uses row + 1).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import sparse

from agent.maths.errors import ParameterError

SCHEDULES = ("none", "assumption1")
_MASK64 = (1 << 64) - 1
_STREAM_LOSS, _STREAM_GE_START, _STREAM_GE_STEP, _STREAM_GE_LOSS, _STREAM_A1_LEN, _STREAM_A1_START = range(1, 7)


def _probability(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ParameterError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class BurstParams:
    """Gilbert-Elliott parameters (see the module docstring)."""

    p_good_bad: float
    p_bad_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0
    block_slots: int = 64

    def __post_init__(self) -> None:
        for name in ("p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            _probability(f"burst {name}", getattr(self, name))
        if self.p_good_bad + self.p_bad_good <= 0:
            raise ParameterError("burst p_good_bad + p_bad_good must be positive")
        if isinstance(self.block_slots, bool) or not isinstance(self.block_slots, int) or self.block_slots < 1:
            raise ParameterError(f"burst block_slots must be a positive integer, got {self.block_slots!r}")

    @property
    def p_bad(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_good_bad / (self.p_good_bad + self.p_bad_good)


@dataclass(frozen=True)
class LinkProfile:
    loss_p: float = 0.0
    burst: BurstParams | None = None
    schedule: str = "none"
    interval_slots: int = 4
    kappa_slots: int = 2
    range_m: float | None = None
    delay_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        _probability("loss_p", self.loss_p)
        if self.schedule not in SCHEDULES:
            raise ParameterError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        for name in ("interval_slots", "kappa_slots", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f"{name} must be an integer, got {value!r}")
        if self.interval_slots < 1:
            raise ParameterError(f"interval_slots must be >= 1, got {self.interval_slots}")
        if not 0 <= self.kappa_slots < self.interval_slots:
            raise ParameterError(
                f"kappa_slots must be in [0, interval_slots), got {self.kappa_slots} with T={self.interval_slots}")
        if self.range_m is not None and not (isinstance(self.range_m, (int, float)) and self.range_m > 0):
            raise ParameterError(f"range_m must be positive, got {self.range_m!r}")
        if not (isinstance(self.delay_s, (int, float)) and math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ParameterError(f"delay_s must be >= 0, got {self.delay_s!r}")

    @property
    def meets_assumption1(self) -> bool:
        """True for an Assumption-1 schedule with kappa <= T/2 and no other random loss."""
        return (self.schedule == "assumption1" and 2 * self.kappa_slots <= self.interval_slots
                and self.loss_p == 0 and self.burst is None)

    @property
    def is_perfect(self) -> bool:
        return (self.loss_p == 0 and self.burst is None and self.schedule == "none"
                and self.range_m is None)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "LinkProfile":
        """A validated profile from a plain dict (e.g. a bus payload); unknown keys are errors."""
        if not isinstance(data, dict):
            raise ParameterError("a link profile must be an object")
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ParameterError(f"unknown link profile fields: {sorted(unknown)}")
        values = dict(data)
        if values.get("burst") is not None:
            if not isinstance(values["burst"], dict):
                raise ParameterError("burst must be an object")
            try:
                values["burst"] = BurstParams(**values["burst"])
            except TypeError as exc:
                raise ParameterError(f"bad burst parameters: {exc}") from None
        return cls(**values)


def _splitmix(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _uniform(seed: int, lo_id, hi_id, slot, stream: int) -> np.ndarray:
    """A uniform number in [0, 1) that depends only on its arguments."""
    with np.errstate(over="ignore"):
        h = _splitmix(np.full(np.shape(lo_id), np.uint64(seed & _MASK64)) ^ np.uint64(stream))
        for part in (lo_id, hi_id, slot):
            h = _splitmix(h ^ np.asarray(part).astype(np.int64).astype(np.uint64))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def _burst_bad(burst: BurstParams, seed: int, lo, hi, slot: int) -> np.ndarray:
    block_start = (slot // burst.block_slots) * burst.block_slots
    bad = _uniform(seed, lo, hi, np.full(lo.shape, block_start), _STREAM_GE_START) < burst.p_bad
    for t in range(block_start + 1, slot + 1):
        draw = _uniform(seed, lo, hi, np.full(lo.shape, t), _STREAM_GE_STEP)
        bad = np.where(bad, draw >= burst.p_bad_good, draw < burst.p_good_bad)
    return bad


def links_up(profile: LinkProfile, i_ids, j_ids, slot: int, distance_m=None) -> np.ndarray:
    """Whether each link (i_ids[k], j_ids[k]) is up at ``slot`` (order of i, j does not matter)."""
    i_ids = np.asarray(i_ids, dtype=np.int64)
    j_ids = np.asarray(j_ids, dtype=np.int64)
    lo, hi = np.minimum(i_ids, j_ids), np.maximum(i_ids, j_ids)
    slot = int(slot)
    seed = int(profile.seed)
    slots = np.full(lo.shape, slot)
    up = np.ones(lo.shape, dtype=bool)
    if profile.loss_p > 0:
        up &= _uniform(seed, lo, hi, slots, _STREAM_LOSS) >= profile.loss_p
    if profile.burst is not None:
        bad = _burst_bad(profile.burst, seed, lo, hi, slot)
        p_loss = np.where(bad, profile.burst.loss_bad, profile.burst.loss_good)
        up &= _uniform(seed, lo, hi, slots, _STREAM_GE_LOSS) >= p_loss
    if profile.schedule == "assumption1" and profile.kappa_slots > 0:
        period = profile.interval_slots
        interval = np.full(lo.shape, slot // period)
        length = np.floor(_uniform(seed, lo, hi, interval, _STREAM_A1_LEN)
                          * (profile.kappa_slots + 1)).astype(int)
        start = np.floor(_uniform(seed, lo, hi, interval, _STREAM_A1_START)
                         * (period - length + 1)).astype(int)
        offset = slot % period
        up &= ~((offset >= start) & (offset < start + length))
    if profile.range_m is not None and distance_m is not None:
        up &= np.asarray(distance_m, dtype=float) <= profile.range_m
    return up


def link_mask(profile: LinkProfile, w, slot: int, positions=None) -> np.ndarray:
    """W(t): W with the links that are down at ``slot`` removed (symmetric)."""
    w = np.asarray(w, dtype=float)
    i, j = np.nonzero(np.triu(w, k=1))
    return masked_adjacency(profile, w, i, j, slot, positions)


def masked_adjacency(profile: LinkProfile, w, i, j, slot: int, positions=None):
    """:func:`link_mask` with W's links (i < j) given, so a loop over slots finds them once.
    A scipy.sparse W gives a sparse W(t)."""
    if profile.is_perfect:
        return w
    distance = None
    if positions is not None and profile.range_m is not None:
        pos = np.asarray(positions, dtype=float)
        distance = np.linalg.norm(pos[i] - pos[j], axis=1)
    up = links_up(profile, i + 1, j + 1, slot, distance)
    iu, ju = i[up], j[up]
    if sparse.issparse(w):
        weight = np.asarray(w[iu, ju]).reshape(-1)
        return sparse.csr_matrix((np.concatenate([weight, weight]),
                                  (np.concatenate([iu, ju]), np.concatenate([ju, iu]))), shape=w.shape)
    w = np.asarray(w, dtype=float)
    out = np.zeros_like(w)
    out[iu, ju] = w[iu, ju]
    out[ju, iu] = w[ju, iu]
    return out
