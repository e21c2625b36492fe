"""The cached, converted Baxter model: built once, reused, rebuilt on change, checked."""

import dataclasses
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from sepn_drake.config import RIGHT_ARM_JOINTS, BaxterModelConfig
from sepn_drake.sim.baxter_model import ModelBuildError, baxter_urdf, example_robot_data_baxter


def _copy_description(tmp_path):
    src = example_robot_data_baxter()
    dst = tmp_path / "baxter_description"
    shutil.copytree(src, dst)
    return dst


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One build of a small model, shared: each build converts every mesh (seconds)."""
    cache = tmp_path_factory.mktemp("cache")
    config = BaxterModelConfig(cache_dir=str(cache), target_triangles=8000,
                               min_triangles_per_mesh=100)
    return config, baxter_urdf(config)


def _one_mesh_description(tmp_path):
    """A copy of the description whose every visual refers to its smallest mesh: a build
    of it loads one mesh, not 24 (the full build is the shared fixture's)."""
    description = _copy_description(tmp_path)
    urdf = description / "urdf" / "baxter.urdf"
    small = "package://example-robot-data/robots/baxter_description/meshes/base/" \
        "pedestal_link_collision.DAE"
    text = re.sub(r'(<visual>.*?<mesh filename=")[^"]*(")', rf"\g<1>{small}\g<2>",
                  urdf.read_text(), flags=re.S)
    urdf.write_text(text)
    return description


def test_cache_is_reused_and_rebuilt_when_settings_change(built, tmp_path):
    config, first = built
    stamp = first.stat().st_mtime_ns
    again = baxter_urdf(config)
    assert again == first and again.stat().st_mtime_ns == stamp  # reused, not rebuilt
    description = _one_mesh_description(tmp_path)
    small = dataclasses.replace(config, cache_dir=str(tmp_path / "cache"))
    one = baxter_urdf(small, description_dir=description)
    assert json.loads((one.parent / "manifest.json").read_text())["meshes"]
    assert baxter_urdf(small, description_dir=description) == one  # reused
    other = baxter_urdf(dataclasses.replace(small, target_triangles=9000),
                        description_dir=description)
    assert other.parent != one.parent and other.is_file()  # new settings, new build
    manifest = json.loads((first.parent / "manifest.json").read_text())
    # Decimated about 20x (the decimator cannot cut some meshes all the way to budget).
    assert manifest["triangles"] < 20000
    # Atomic builds leave no temporary directories behind.
    assert not [p for p in Path(config.cache_dir).iterdir() if ".tmp-" in p.name]
    # Every mesh is an OBJ with normals; no COLLADA reference is left in the URDF.
    text = first.read_text()
    assert ".DAE" not in text and ".obj" in text
    for rel in manifest["meshes"]:
        obj = (first.parent / rel).read_text()
        assert "\nvn " in obj and "\nf " in obj


def test_missing_cache_is_named(tmp_path):
    config = BaxterModelConfig(cache_dir=str(tmp_path / "empty"))
    with pytest.raises(ModelBuildError, match="does not exist"):
        baxter_urdf(config, build_if_missing=False)


def test_damaged_cache_file_is_named(built, tmp_path):
    """A copy of the shared build, one mesh cut short."""
    config, urdf = built
    shutil.copytree(urdf.parent, tmp_path / urdf.parent.name)
    config = dataclasses.replace(config, cache_dir=str(tmp_path))
    victim = next((tmp_path / urdf.parent.name / "meshes").rglob("*.obj"))
    victim.write_text(victim.read_text()[:100])
    with pytest.raises(ModelBuildError, match=victim.name):
        baxter_urdf(config)


def test_broken_mesh_is_named(tmp_path):
    description = _copy_description(tmp_path)
    broken = description / "meshes" / "wrist" / "W2.DAE"
    broken.write_bytes(b"<COLLADA>this is not a mesh")
    config = BaxterModelConfig(cache_dir=str(tmp_path / "cache"))
    with pytest.raises(ModelBuildError, match="W2.DAE"):
        baxter_urdf(config, description_dir=description)
    assert not list((tmp_path / "cache").glob("baxter-*"))  # nothing half-built kept


def test_only_the_right_arm_moves_with_urdf_limits(station):
    import xml.etree.ElementTree as ET

    plant = station.GetSubsystemByName("plant")
    assert plant.num_positions() == 7 and plant.num_actuators() == 7
    upstream = ET.parse(example_robot_data_baxter() / "urdf" / "baxter.urdf").getroot()
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for i, name in enumerate(RIGHT_ARM_JOINTS):
        limit = next(j for j in upstream.findall("joint") if j.attrib["name"] == name).find(
            "limit")
        assert lower[i] == pytest.approx(float(limit.attrib["lower"]))
        assert upper[i] == pytest.approx(float(limit.attrib["upper"]))
        joint = plant.GetJointByName(name)
        assert joint.position_start() == i
    assert np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))
