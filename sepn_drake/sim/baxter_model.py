"""Builds the renderable Baxter model from example-robot-data, into a cache.

Rethink's URDF ships COLLADA meshes, which Drake's VTK renderer does not load, and some of
them are triangle soups of ~75k faces. On first use this module converts every visual mesh
to an OBJ with normals (vertices merged, then decimated to a triangle budget), rewrites the
URDF so that only the right arm's seven joints move (every other joint is welded at its
nominal value from the config) and drops collision geometry (the station is a
position-controlled arm in free space, as the paper's kinematic simulator).

The result lives in ``<cache>/baxter-<key>/`` where the key hashes the upstream files, the
settings and ``MODEL_FORMAT_VERSION``: a change of any of them builds a new directory. Each
build is written to a temporary directory and renamed into place, so an interrupted build
never leaves a half-written model, and the manifest records a checksum of every file so a
damaged cache is named instead of rendered.
"""


import argparse
import dataclasses
import hashlib
import json
import os
import shutil
import site
import sys
import sysconfig
import tempfile
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from tqdm import tqdm

# The model's settings and the arm's joints belong to the base layer (config.py).
from ..config import RIGHT_ARM_JOINTS, BaxterModelConfig, cache_dir

# Bump when the conversion below changes what it writes.
MODEL_FORMAT_VERSION = 5

PART_NAMES = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


class ModelBuildError(RuntimeError):
    """The Baxter model could not be built or loaded; the message names the file."""


def example_robot_data_baxter() -> Path:
    """The baxter_description directory installed by the example-robot-data package.

    The package installs under ``<site-packages>/cmeel.prefix/share``; every entry of
    ``sys.path`` is searched, so a virtual environment that sees the system's packages
    finds it too.
    """
    roots = [Path(p) for p in sys.path if p]
    roots += [Path(sysconfig.get_paths()[k]) for k in ("purelib", "platlib")]
    roots += [Path(p) for p in site.getsitepackages()]
    candidates = list(dict.fromkeys(
        r / "cmeel.prefix" / "share" / "example-robot-data" / "robots" / "baxter_description"
        for r in roots))
    for path in candidates:
        if (path / "urdf" / "baxter.urdf").is_file():
            return path
    raise ModelBuildError(
        "Baxter's URDF was not found (searched cmeel.prefix/share/example-robot-data under "
        "every sys.path entry). Install it with `pip install example-robot-data`.")


def cache_root(config: BaxterModelConfig) -> Path:
    if config.cache_dir:
        return Path(config.cache_dir).expanduser()
    return cache_dir()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _visual_mesh_uris(urdf: ET.Element) -> list[str]:
    """Mesh URIs of the visual geometry (one entry per instance)."""
    return [m.attrib["filename"] for v in urdf.iter("visual") for m in v.iter("mesh")]


def _resolve(uri: str, description_dir: Path) -> Path:
    prefix = "package://example-robot-data/robots/baxter_description/"
    if not uri.startswith(prefix):
        raise ModelBuildError(f"Unexpected mesh URI {uri!r} in Baxter's URDF.")
    return description_dir / uri[len(prefix):]


def model_key(config: BaxterModelConfig, description_dir: Path) -> str:
    """Hash of everything the built model depends on."""
    urdf_path = description_dir / "urdf" / "baxter.urdf"
    urdf = ET.parse(urdf_path).getroot()
    h = hashlib.sha256()
    h.update(f"format={MODEL_FORMAT_VERSION}".encode())
    settings = dataclasses.asdict(config)
    settings.pop("cache_dir")
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(_sha256(urdf_path).encode())
    for uri in sorted(set(_visual_mesh_uris(urdf))):
        path = _resolve(uri, description_dir)
        stat = path.stat() if path.exists() else None
        h.update(f"{uri}:{stat.st_size if stat else -1}:{stat.st_mtime_ns if stat else -1}"
                 .encode())
    return h.hexdigest()[:16]


def _load_mesh(path: Path):
    import trimesh  # the mesh tools are only needed to build the cache, and slow to import

    if not path.is_file():
        raise ModelBuildError(f"Mesh {path} is missing; reinstall example-robot-data.")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scene = trimesh.load(str(path), force="scene")
        mesh = scene.to_geometry()
    except Exception as e:  # trimesh raises many kinds for a broken file
        raise ModelBuildError(f"Mesh {path} could not be read ({type(e).__name__}: {e}). "
                              "Reinstall example-robot-data or fix the file.") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ModelBuildError(f"Mesh {path} holds no triangles; it cannot be rendered.")
    # Rethink's DAEs are triangle soups; merging by position lets decimation collapse
    # edges instead of shrinking every triangle into a dot.
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def _cluster_vertices(mesh, voxel: float):
    """Vertex clustering on a grid of ``voxel`` metres: robust, never opens a surface."""
    import trimesh

    cells = np.floor(mesh.vertices / voxel).astype(np.int64)
    _, cluster, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    centres = np.zeros((len(counts), 3))
    np.add.at(centres, cluster, mesh.vertices)
    centres /= counts[:, None]
    faces = cluster[mesh.faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]  # each collapsed triangle once, original winding
    return trimesh.Trimesh(centres, faces, process=True)


def _decimate(mesh, target: int):
    """Cuts ``mesh`` to about ``target`` triangles without losing visible surface.

    Quadric decimation keeps shapes best, but on meshes with nested or doubled surfaces
    (the pedestal's column) it deletes whole faces; when it loses more than 3% of the
    surface area, vertex clustering with the coarsest grid that meets the budget is used.
    """
    import fast_simplification
    import trimesh

    if target >= len(mesh.faces):
        return mesh
    v, f = fast_simplification.simplify(mesh.vertices.astype(np.float32),
                                        mesh.faces.astype(np.int32), target_count=target)
    quadric = trimesh.Trimesh(v.astype(np.float64), f, process=True)
    if quadric.area >= 0.97 * mesh.area:
        return quadric
    voxel = float(mesh.extents.max()) / 400.0
    clustered = _cluster_vertices(mesh, voxel)
    while len(clustered.faces) > target:
        voxel *= 1.25
        clustered = _cluster_vertices(mesh, voxel)
    return clustered


def _write_obj(mesh, path: Path) -> None:
    mesh.fix_normals()
    normals = mesh.vertex_normals
    lines = ["# written by sepn_drake.sim.baxter_model"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in normals]
    lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in mesh.faces + 1]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def _weld_at(joint: ET.Element, q: float) -> None:
    """Turns a moving joint into a fixed one at position q (folds q into its origin)."""
    origin = joint.find("origin")
    xyz = np.array([float(s) for s in (origin.attrib.get("xyz", "0 0 0").split()
                                       if origin is not None else "0 0 0".split())])
    rpy = np.array([float(s) for s in (origin.attrib.get("rpy", "0 0 0").split()
                                       if origin is not None else "0 0 0".split())])
    axis_el = joint.find("axis")
    axis = np.array([float(s) for s in axis_el.attrib["xyz"].split()]) \
        if axis_el is not None else np.array([1.0, 0.0, 0.0])
    axis = axis / np.linalg.norm(axis)
    X_PJ = RigidTransform(RollPitchYaw(rpy), xyz)
    if joint.attrib["type"] == "prismatic":
        X_JC = RigidTransform(axis * q)
    else:
        X_JC = RigidTransform(RotationMatrix(AngleAxis(q, axis)), [0, 0, 0])
    X_PC = X_PJ @ X_JC
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    origin.attrib["xyz"] = " ".join(f"{v:.9g}" for v in X_PC.translation())
    origin.attrib["rpy"] = " ".join(
        f"{v:.9g}" for v in RollPitchYaw(X_PC.rotation()).vector())
    joint.attrib["type"] = "fixed"
    for tag in ("axis", "limit", "dynamics", "mimic", "safety_controller", "calibration"):
        for el in joint.findall(tag):
            joint.remove(el)


def _triangle_budget(counts: dict[str, int], instances: dict[str, int],
                     config: BaxterModelConfig) -> dict[str, int]:
    """Triangles per mesh: proportional to its size, never below the per-mesh floor.

    Meshes whose share would fall below the floor keep min(size, floor); the rest of the
    budget is shared among the others in proportion to their size.
    """
    if not config.decimate:
        return dict(counts)
    floor = config.min_triangles_per_mesh
    fixed: dict[str, int] = {}
    while True:
        free = [u for u in counts if u not in fixed]
        spent = sum(fixed[u] * instances[u] for u in fixed)
        total = sum(counts[u] * instances[u] for u in free)
        ratio = min(1.0, max(config.target_triangles - spent, 0) / max(total, 1))
        small = [u for u in free if counts[u] * ratio < min(counts[u], floor)]
        if not small:
            break
        for u in small:
            fixed[u] = min(counts[u], floor)
    budget = {u: int(counts[u] * ratio) for u in counts if u not in fixed}
    budget.update(fixed)
    return budget


def _build(config: BaxterModelConfig, description_dir: Path, out: Path) -> None:
    urdf_path = description_dir / "urdf" / "baxter.urdf"
    tree = ET.parse(urdf_path)
    root = tree.getroot()

    unknown = set(config.nominal_positions) - {j.attrib["name"] for j in root.findall("joint")}
    if unknown:
        raise ModelBuildError(f"nominal_positions names joints not in Baxter's URDF: "
                              f"{sorted(unknown)}")
    for joint in root.findall("joint"):
        name = joint.attrib["name"]
        if joint.attrib["type"] != "fixed" and name not in RIGHT_ARM_JOINTS:
            _weld_at(joint, config.nominal_positions.get(name, 0.0))
    for link in root.iter("link"):
        for col in link.findall("collision"):
            link.remove(col)
    for tag in ("transmission", "gazebo"):
        for el in root.findall(tag):
            root.remove(el)

    uris = _visual_mesh_uris(root)
    instances = {u: uris.count(u) for u in set(uris)}
    meshes = {}
    for uri in tqdm(sorted(instances), desc="loading Baxter meshes", leave=False):
        meshes[uri] = _load_mesh(_resolve(uri, description_dir))
    budget = _triangle_budget({u: len(m.faces) for u, m in meshes.items()}, instances, config)
    files = {}
    for uri in tqdm(sorted(meshes), desc="converting meshes to OBJ", leave=False):
        rel = Path("meshes") / Path(uri.split("baxter_description/meshes/")[1]).with_suffix(
            ".obj")
        mesh = _decimate(meshes[uri], budget[uri])
        _write_obj(mesh, out / rel)
        files[uri] = (rel, len(mesh.faces))
    for mesh_el in root.iter("mesh"):
        uri = mesh_el.attrib["filename"]
        if uri in files:
            mesh_el.attrib["filename"] = str(files[uri][0])
    tree.write(out / "baxter.urdf")

    manifest = {
        "format_version": MODEL_FORMAT_VERSION,
        "source_urdf": str(urdf_path),
        "settings": {k: v for k, v in dataclasses.asdict(config).items() if k != "cache_dir"},
        "triangles": sum(files[u][1] * instances[u] for u in files),
        "meshes": {str(rel): {"source": u, "triangles": n} for u, (rel, n) in files.items()},
        "sha256": {str(p.relative_to(out)): _sha256(p) for p in sorted(out.rglob("*"))
                   if p.is_file()},
    }
    # The manifest is written last: a directory without it is not a finished build.
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))


def _check(model_dir: Path) -> dict:
    manifest_path = model_dir / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as e:
        raise ModelBuildError(f"Baxter model cache {model_dir} has no readable manifest "
                              f"({e}); delete the directory to rebuild it.") from e
    for rel, digest in manifest["sha256"].items():
        path = model_dir / rel
        if not path.is_file() or _sha256(path) != digest:
            raise ModelBuildError(f"Baxter model file {path} is missing or damaged; delete "
                                  f"{model_dir} to rebuild it.")
    return manifest


def baxter_urdf(config: BaxterModelConfig | None = None, *,
                build_if_missing: bool = True, description_dir: Path | None = None) -> Path:
    """Path of the renderable Baxter URDF, building it on first use.

    With ``build_if_missing=False`` a model that is not in the cache raises
    ``ModelBuildError`` naming the expected directory instead of building it.
    ``description_dir`` overrides where Baxter's description is read from (default: the
    installed example-robot-data package).
    """
    config = config or BaxterModelConfig()
    description_dir = Path(description_dir) if description_dir else example_robot_data_baxter()
    root = cache_root(config)
    model_dir = root / f"baxter-{model_key(config, description_dir)}"
    if not (model_dir / "manifest.json").is_file():
        if not build_if_missing:
            raise ModelBuildError(
                f"Baxter model cache {model_dir} does not exist. Build it with "
                "`python -m sepn_drake.sim.baxter_model` (or call baxter_urdf() with "
                "build_if_missing=True).")
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{model_dir.name}.tmp-", dir=root))
        try:
            _build(config, description_dir, tmp)
            try:
                os.rename(tmp, model_dir)
            except OSError:
                # Another process finished the same build first; its copy is as good.
                if not (model_dir / "manifest.json").is_file():
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    _check(model_dir)
    return model_dir / "baxter.urdf"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Build the cached Baxter render model.")
    parser.add_argument("--full-detail", action="store_true", help="do not decimate")
    args = parser.parse_args(argv)
    path = baxter_urdf(BaxterModelConfig(decimate=not args.full_detail))
    manifest = json.loads((path.parent / "manifest.json").read_text())
    print(f"{path} ({manifest['triangles']} triangles)")


if __name__ == "__main__":
    main()
