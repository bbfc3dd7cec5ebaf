"""Link impairments (docs/link.md): the pure model, its config/flag parsing, and the
``rdv-mav link`` UDP proxy. The SITL's simulated radio uses the same model in simulated time."""

from rdv_mav.link.impairment import (
    IDEAL,
    ChannelCounters,
    GilbertElliott,
    ImpairedChannel,
    ImpairmentSpec,
    JitterDistribution,
    derive_seed,
)

__all__ = [
    "IDEAL",
    "ChannelCounters",
    "GilbertElliott",
    "ImpairedChannel",
    "ImpairmentSpec",
    "JitterDistribution",
    "derive_seed",
]
