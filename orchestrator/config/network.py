"""The ``network`` section: link conditions with tc-netem's vocabulary, per link and over time.

Defaults and enumerations are the shim's (network.shim.schedule, network.shim.netem): one
place. Numbers are in netem's units as tc takes them: percent, ms, bits/s, bytes, packets.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from haptic_coop.network.shim.netem import DISTRIBUTIONS, JITTER_CORRELATION_MODES, TABLE_DISTRIBUTIONS
from haptic_coop.network.shim.schedule import (
    DEFAULT_CONDITIONS,
    GEMODEL_DEFAULTS,
    LOSS_MODELS,
    LOSS_STATE_DEFAULTS,
    RATE_DEFAULTS,
    REORDER_DEFAULTS,
    SLOT_DEFAULTS,
    WIRE_OVERHEAD_BYTES,
)
from haptic_coop.network.wire.codec import state_size
from haptic_coop.orchestrator.config.fields import Index, NonNegative, Percent, Positive, _NoBool, _Strict
from haptic_coop.peer.model.couplers import STALE_POLICIES

Distribution = Literal[DISTRIBUTIONS]  # type: ignore[valid-type]  # the shim's enumeration, one place
Stale = Literal[STALE_POLICIES]  # type: ignore[valid-type]  # the model's enumeration
TableDistribution = Literal[TABLE_DISTRIBUTIONS]  # type: ignore[valid-type]
CorrelationMode = Literal[JITTER_CORRELATION_MODES]  # type: ignore[valid-type]
Count = Annotated[int, _NoBool, Field(ge=0, le=2**31 - 1)]
# A negative packet overhead may at most cancel the smallest packet (the kernel adds it to a u64).
_SMALLEST_PACKET = int(state_size(1, 0, 0)) + WIRE_OVERHEAD_BYTES
Overhead = Annotated[int, _NoBool, Field(ge=-_SMALLEST_PACKET, le=2**31 - 1)]
D = DEFAULT_CONDITIONS


class GilbertElliott(_Strict):
    """netem ``loss gemodel p [r [1-h [1-k]]]``, all in percent."""

    p: Percent  # good → bad transition probability
    r: Percent | None = GEMODEL_DEFAULTS["r"]  # bad → good; unset: 100 − p, as tc does
    one_minus_h: Percent = GEMODEL_DEFAULTS["one_minus_h"]  # loss probability in the bad state (1-h)
    one_minus_k: Percent = GEMODEL_DEFAULTS["one_minus_k"]  # loss probability in the good state (1-k)


class FourState(_Strict):
    """netem ``loss state p13 [p31 [p32 [p23 p14]]]``, all in percent (the GI 4-state Markov model)."""

    p13: Percent  # transmitted in a gap → lost in a burst
    p31: Percent | None = LOSS_STATE_DEFAULTS["p31"]  # burst loss → gap; unset: 100 − p13, as tc does
    p32: Percent = LOSS_STATE_DEFAULTS["p32"]  # burst loss → transmitted in a burst
    p23: Percent = LOSS_STATE_DEFAULTS["p23"]  # transmitted in a burst → burst loss
    p14: Percent = LOSS_STATE_DEFAULTS["p14"]  # transmitted in a gap → isolated loss

    @model_validator(mode="after")
    def _sums(self):
        # loss_4state compares with p13 + p14 and p31 + p32 as u32 sums: above 100 % they wrap.
        if self.p13 + self.p14 > 100:
            raise ValueError(f"p13 + p14 must be <= 100, got {self.p13 + self.p14:g}")
        p31 = 100 - self.p13 if self.p31 is None else self.p31
        if p31 + self.p32 > 100:
            raise ValueError(f"p31 + p32 must be <= 100, got {p31 + self.p32:g}")
        return self


class Reorder(_Strict):
    """netem ``reorder P [C] [gap G]``: percent 0 is no reordering."""

    percent: Percent
    correlation: Percent = REORDER_DEFAULTS["correlation"]
    gap: Annotated[int, _NoBool, Field(ge=0, le=2**32 - 1)] = REORDER_DEFAULTS["gap"]  # 0 is 1, as tc makes it


class Rate(_Strict):
    """netem ``rate RATE [PACKETOVERHEAD [CELLSIZE [CELLOVERHEAD]]]``."""

    bits_per_s: Annotated[float, _NoBool, Field(ge=0, le=8 * (2**64 - 1), allow_inf_nan=False)]  # 0: no rate
    packet_overhead: Overhead = RATE_DEFAULTS["packet_overhead"]  # bytes added to every packet
    cell_size: Annotated[int, _NoBool, Field(ge=0, le=2**32 - 1)] = RATE_DEFAULTS["cell_size"]  # bytes; 0: no cells
    cell_overhead: Annotated[int, _NoBool, Field(ge=-(2**31), le=2**31 - 1)] = RATE_DEFAULTS["cell_overhead"]

    @model_validator(mode="after")
    def _units(self):
        if 0 < self.bits_per_s < 8:
            raise ValueError(f"bits_per_s must be 0 (no rate) or >= 8 (one byte/s), got {self.bits_per_s:g}")
        if self.cell_size and self.cell_size + self.cell_overhead < 0:
            raise ValueError(f"cell_size + cell_overhead must be >= 0, got {self.cell_size + self.cell_overhead}")
        return self


class Slot(_Strict):
    """netem ``slot MIN [MAX] [packets N] [bytes B]`` or ``slot distribution D DELAY JITTER [packets N] [bytes B]``."""

    min_delay_ms: NonNegative | None = SLOT_DEFAULTS["min_delay_ms"]
    max_delay_ms: NonNegative | None = SLOT_DEFAULTS["max_delay_ms"]  # unset: min_delay_ms
    distribution: TableDistribution | None = SLOT_DEFAULTS["distribution"]
    delay_ms: NonNegative | None = SLOT_DEFAULTS["delay_ms"]
    jitter_ms: Positive | None = SLOT_DEFAULTS["jitter_ms"]
    packets: Count = SLOT_DEFAULTS["packets"]  # per slot; 0: no limit
    bytes: Count = SLOT_DEFAULTS["bytes"]  # per slot; 0: no limit

    @model_validator(mode="after")
    def _one_form(self):
        uniform = self.min_delay_ms is not None or self.max_delay_ms is not None
        dist = self.distribution is not None or self.delay_ms is not None or self.jitter_ms is not None
        if uniform == dist:
            raise ValueError("give min_delay_ms [max_delay_ms], or distribution with delay_ms and jitter_ms")
        if uniform:
            if self.min_delay_ms is None:
                raise ValueError("min_delay_ms is required with max_delay_ms")
            if self.max_delay_ms is not None and self.max_delay_ms < self.min_delay_ms:
                raise ValueError(
                    f"max_delay_ms must be >= min_delay_ms ({self.min_delay_ms:g}), got {self.max_delay_ms:g}"
                )
        elif self.distribution is None or self.delay_ms is None or self.jitter_ms is None:
            raise ValueError("the distribution form needs distribution, delay_ms and jitter_ms")
        return self


def _one_loss_model(entry) -> None:
    given = [k for k in LOSS_MODELS if getattr(entry, k) is not None and (k != "loss" or entry.loss > 0)]
    if len(given) > 1:
        raise ValueError(f"set one loss model, not {' and '.join(given)}")


class LinkConditions(_Strict):
    """Conditions of a directed link, as tc-netem gives them. Every field optional: unset inherits."""

    delay_ms: NonNegative | None = None
    jitter_ms: NonNegative | None = None
    jitter_distribution: Distribution | None = None
    jitter_correlation: Percent | None = None
    jitter_correlation_mode: CorrelationMode | None = None
    loss: Percent | None = None
    loss_correlation: Percent | None = None
    gemodel: GilbertElliott | None = None
    loss_state: FourState | None = None
    duplicate: Percent | None = None
    duplicate_correlation: Percent | None = None
    corrupt: Percent | None = None
    corrupt_correlation: Percent | None = None
    reorder: Reorder | None = None
    rate: Rate | None = None
    slot: Slot | None = None
    limit: Count | None = None

    @model_validator(mode="after")
    def _loss_models(self):
        _one_loss_model(self)
        return self


class LinkOverride(LinkConditions):
    src: Index  # sender index
    dst: Index  # receiver index


class ScheduleEntry(LinkConditions):
    """From ``start_s`` (until ``end_s``, or the end), the given conditions replace the link's.

    ``src``/``dst`` restrict it to links from / to one peer; unset means every link.
    """

    start_s: NonNegative
    end_s: NonNegative | None = None
    src: Index | None = None
    dst: Index | None = None

    @model_validator(mode="after")
    def _ordered(self):
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s must be > start_s ({self.start_s}), got {self.end_s}")
        return self


class NetworkConfig(_Strict):
    """Defaults for every directed link i→j; ``links`` and ``schedule`` refine them."""

    delay_ms: NonNegative = D["delay_ms"]  # T_d, one-way delay
    jitter_ms: NonNegative = D["jitter_ms"]
    jitter_distribution: Distribution = D["jitter_distribution"]
    jitter_correlation: Percent = D["jitter_correlation"]
    jitter_correlation_mode: CorrelationMode = D["jitter_correlation_mode"]  # not netem's when "high_bits"
    loss: Percent = D["loss"]  # percent, as netem `loss random`
    loss_correlation: Percent = D["loss_correlation"]
    gemodel: GilbertElliott | None = D["gemodel"]
    loss_state: FourState | None = D["loss_state"]
    duplicate: Percent = D["duplicate"]
    duplicate_correlation: Percent = D["duplicate_correlation"]
    corrupt: Percent = D["corrupt"]
    corrupt_correlation: Percent = D["corrupt_correlation"]
    reorder: Reorder | None = D["reorder"]
    rate: Rate | None = D["rate"]
    slot: Slot | None = D["slot"]
    limit: Count = D["limit"]
    seed: Annotated[int, _NoBool, Field(ge=0, lt=2**63)] = 0
    stale: Stale = "hold"  # a neighbour state m < k steps old at update k: held, or dead-reckoned by (k − m)·T·v
    playout_ms: NonNegative = 0.0  # every receiver's jitter buffer: message m used from m + round(P/T) at the earliest
    links: list[LinkOverride] = []
    schedule: list[ScheduleEntry] = []

    @model_validator(mode="after")
    def _loss_models(self):
        _one_loss_model(self)
        return self
