"""The ``network`` section: link conditions with tc-netem's vocabulary, per link and over time."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from network.shim.netem import DISTRIBUTIONS
from orchestrator.config.fields import Index, NonNegative, Percent, _NoBool, _Strict

Distribution = Literal[DISTRIBUTIONS]  # type: ignore[valid-type]  # the shim's enumeration, one place


class GilbertElliott(_Strict):
    """netem ``loss gemodel p r 1-h 1-k``, all in percent."""

    p: Percent  # good → bad transition probability
    r: Percent = 100.0  # bad → good transition probability
    one_minus_h: Percent = 100.0  # loss probability in the bad state (1-h)
    one_minus_k: Percent = 0.0  # loss probability in the good state (1-k)


class LinkConditions(_Strict):
    """Conditions of a directed link, as tc-netem gives them. Every field optional: unset inherits."""

    delay_ms: NonNegative | None = None
    jitter_ms: NonNegative | None = None
    jitter_distribution: Distribution | None = None
    jitter_correlation: Percent | None = None
    loss: Percent | None = None
    loss_correlation: Percent | None = None
    gemodel: GilbertElliott | None = None
    duplicate: Percent | None = None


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

    delay_ms: NonNegative = 1.0  # T_d, one-way delay
    jitter_ms: NonNegative = 0.0
    jitter_distribution: Distribution = "uniform"
    jitter_correlation: Percent = 0.0
    loss: Percent = 0.0  # percent, as netem `loss random`
    loss_correlation: Percent = 0.0
    gemodel: GilbertElliott | None = None
    duplicate: Percent = 0.0
    seed: Annotated[int, _NoBool, Field(ge=0, lt=2**63)] = 0
    links: list[LinkOverride] = []
    schedule: list[ScheduleEntry] = []

    @model_validator(mode="after")
    def _loss_models(self):
        if self.gemodel is not None and self.loss > 0:
            raise ValueError("set either loss or gemodel, not both")
        return self
