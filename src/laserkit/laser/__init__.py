"""Laser light in images: spots (detect, classify colour, subpixel centre) and stripes
(per-column subpixel peaks)."""

from laserkit.laser.spots import (
    Rejection,
    Spot,
    SpotParams,
    SpotResult,
    colour_excess,
    detect_spots,
    refine_centre,
    synthesize_template,
)
from laserkit.laser.stripes import (
    StripeCandidates,
    StripeParams,
    StripeResult,
    estimate_noise,
    extract_stripe,
    extract_stripe_batch,
)

__all__ = [
    "Spot",
    "SpotResult",
    "SpotParams",
    "Rejection",
    "detect_spots",
    "refine_centre",
    "colour_excess",
    "synthesize_template",
    "StripeResult",
    "StripeParams",
    "StripeCandidates",
    "extract_stripe",
    "extract_stripe_batch",
    "estimate_noise",
]
