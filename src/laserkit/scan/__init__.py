"""Conveyor scanning (pickcell): profiles -> point cloud -> height map -> pieces."""

from laserkit.scan.belt import (
    BeltCalibration,
    calibrate_belt,
)
from laserkit.scan.cloud import (
    PointCloud,
    read_ply,
    write_ply,
)
from laserkit.scan.heightmap import (
    HeightMap,
    build_heightmap,
)
from laserkit.scan.manifest import (
    ScanManifest,
    load_manifest,
    save_manifest,
)
from laserkit.scan.pieces import (
    Piece,
    find_pieces,
    measure_pieces,
    segment_pieces,
)
from laserkit.scan.pipeline import (
    ScanResult,
    ScanSetup,
    SkippedFrame,
    scan_folder,
    scan_pieces,
)

__all__ = [
    "ScanResult",
    "ScanSetup",
    "SkippedFrame",
    "scan_pieces",
    "scan_folder",
    "Piece",
    "find_pieces",
    "measure_pieces",
    "segment_pieces",
    "HeightMap",
    "build_heightmap",
    "PointCloud",
    "read_ply",
    "write_ply",
    "ScanManifest",
    "load_manifest",
    "save_manifest",
    "BeltCalibration",
    "calibrate_belt",
]
