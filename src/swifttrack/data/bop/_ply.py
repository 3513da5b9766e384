"""BOP model PLYs: triangle meshes with optional vertex colours, ascii or binary (plyfile)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from swifttrack.data.bop._json import BopFormatError


@dataclass
class PlyMesh:
    """A triangle mesh as stored in a BOP model PLY.

    Attributes:
        vertices_mm: (V, 3) float32 vertex positions, mm, model frame.
        faces: (T, 3) int32 vertex indices, or None.
        colors: (V, 3) uint8 RGB vertex colours, or None.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray | None = None
    colors: np.ndarray | None = None


def write_ply(path: Path, mesh: PlyMesh, binary: bool = True) -> None:
    """Writes a PLY mesh (binary little-endian or ascii) with plyfile.

    Args:
        path: Destination ``.ply``.
        mesh: Vertices in mm, optional triangle faces and RGB vertex colours.
        binary: Binary little-endian if True, else ascii.
    """
    v = np.asarray(mesh.vertices_mm, dtype=np.float32)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if mesh.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.empty(len(v), dtype=fields)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if mesh.colors is not None:
        c = np.asarray(mesh.colors, dtype=np.uint8)
        vert["red"], vert["green"], vert["blue"] = c[:, 0], c[:, 1], c[:, 2]
    elements = [PlyElement.describe(vert, "vertex")]
    if mesh.faces is not None:
        f = np.asarray(mesh.faces, dtype=np.int32)
        face = np.empty(len(f), dtype=[("vertex_indices", "i4", (3,))])
        face["vertex_indices"] = f
        elements.append(PlyElement.describe(face, "face"))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        PlyData(elements, text=not binary).write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_ply(path: Path) -> PlyMesh:
    """Reads a PLY mesh (ascii or binary).

    Args:
        path: A ``.ply`` file with a ``vertex`` element (x, y, z in mm).

    Returns:
        The mesh; faces and colours are None where the file has none.

    Raises:
        BopFormatError: If the file is missing, unreadable or lacks x/y/z vertices.
    """
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: model PLY not found.")
    try:
        ply = PlyData.read(str(path))
        vert = ply["vertex"].data
        xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float32)
    except Exception as e:  # plyfile raises several types
        raise BopFormatError(f"{path}: cannot read PLY vertices x, y, z ({e}).") from None
    names = vert.dtype.names or ()
    colors = None
    if {"red", "green", "blue"} <= set(names):
        colors = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.uint8)
    faces = None
    if "face" in ply:
        fd = ply["face"].data
        key = "vertex_indices" if "vertex_indices" in fd.dtype.names else fd.dtype.names[0]
        try:
            faces = np.stack(list(fd[key])).astype(np.int32)
        except ValueError:  # mixed polygon sizes: keep triangles only
            faces = np.stack([f for f in fd[key] if len(f) == 3]).astype(np.int32)
    return PlyMesh(xyz, faces, colors)
