"""Laser light in images: spots (detect, classify colour, subpixel centre) and stripes
(per-column subpixel peaks)."""
