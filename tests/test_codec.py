"""The PyO3 codec: round trips, errors, the same bytes as the Rust side, and typed stubs
that match the built module."""

from __future__ import annotations

import ast
import inspect
import json
from pathlib import Path

import pytest
from conftest import inspect_frames, run_salsa
from mcap.reader import make_reader

from salsa_workers import _codec

STUBS = Path(_codec.__file__).with_name("_codec.pyi") if Path(_codec.__file__).with_name("_codec.pyi").exists() else \
    Path(__file__).resolve().parents[1] / "workers" / "salsa_workers" / "_codec.pyi"


def item():
    return {
        "item_id": "a.bag/3", "bag": "a.bag", "frame_index": 3, "stamp_ns": 1_634_000_000_400_000_000, "dataset_seed": 2**64 - 5,
        "waypoints": [[0.4 * i, 0.01, -0.2] for i in range(1, 9)],
        "camera": {"width": 1280, "height": 720, "fx": 640.0, "fy": 640.0, "cx": 640.0, "cy": 360.0,
                   "mount_xyz": [0.25, 0.0, 0.45], "mount_rpy": [0.0, 0.1, 0.0], "base_height_m": 0.0635,
                   "intrinsics_source": "camera_info", "mount_source": "profile"},
        "image_format": "jpeg", "image": b"\xff\xd8abc\xff\xd9", "options_json": "{}",
        "obstacles_x": [1.5, -0.25], "obstacles_y": [0.5, 3.0],
        "nearby": [{"stamp_ns": 7, "image_format": "jpeg", "image": b"\xff\xd8near\xff\xd9"}],
    }


def result():
    pair = {"pair_id": "p1", "variant": "object/0", "kind": "object", "category": "trash_can", "attributes": [], "contrast": "",
            "boxes": [[1.0, 2.0, 3.0, 4.0]], "path_distance": [0.5], "saliency_person": 30.0, "saliency_edited": 12.5,
            "prompt_id": "trash_can", "prompt_version": "1", "seed": 2**63 + 1, "psnr_outside_mask": 100.0, "seam": 1.5, "real_fill_share": 0.25, "off_surface_share": 0.5, "cloned_share": 0.125, "verified": True,
            "drop_reason": "", "patch": (4, 5, 60, 70), "patch_png": b"\x89PNG...", "mask_png": b"\x89PNG.."}
    return {"item_id": "a.bag/3", "worker_id": "w1", "status": 0, "reason": "", "people": [], "backends_json": "{}",
            "timings_json": "{}", "pairs": [pair]}


def test_round_trips():
    assert _codec.decode_work_item(_codec.encode_work_item(item())) == item()
    assert _codec.decode_work_result(_codec.encode_work_result(result())) == result()


def test_bad_bytes_and_bad_dicts_give_clear_errors():
    enc = _codec.encode_work_item(item())
    with pytest.raises(_codec.SchemaError, match="salsa_msgs/WorkItem"):
        _codec.decode_work_item(enc[:-3])
    with pytest.raises(_codec.SchemaError, match="left over"):
        _codec.decode_work_result(_codec.encode_work_result(result()) + b"\0")
    bad = item()
    del bad["image"]
    with pytest.raises(KeyError, match="image"):
        _codec.encode_work_item(bad)
    bad = item()
    bad["waypoints"] = bad["waypoints"][:3]
    with pytest.raises(ValueError, match="waypoints"):
        _codec.encode_work_item(bad)
    # A misspelt key is refused, naming it and the keys there are.
    bad = result()
    bad["pairs"][0]["drop_reson"] = bad["pairs"][0].pop("drop_reason")
    with pytest.raises(KeyError, match="unknown key .drop_reson.*drop_reason"):
        _codec.encode_work_result(bad)
    # The record's own rules hold on this side too: two coordinate arrays of one length.
    bad = item()
    bad["obstacles_y"] = [0.5]
    with pytest.raises(_codec.SchemaError, match="obstacles_y"):
        _codec.encode_work_item(bad)
    bad = result()
    bad["pairs"][0]["boxes"] = [[1.0, 2.0, 3.0]]
    with pytest.raises(ValueError, match="boxes"):
        _codec.encode_work_result(bad)


def test_frames_decode_as_inspect_prints_them(make_bag, tmp_path):
    bag = make_bag("codec", robot="jackal", compression="lz4", seconds=6.0, camera_rate=6.0)
    run_salsa("label", bag, "--out", tmp_path / "ds")
    ours = []
    with open(tmp_path / "ds" / "frames.mcap", "rb") as f:
        for _, _channel, message in make_reader(f).iter_messages(topics=["/salsa/frames"]):
            ours.append(_codec.decode_frame(message.data))
    # `inspect` adds `people` (the build's detections), which the frame record does not hold.
    assert sorted(ours, key=lambda f: f["stamp_ns"]) == [{k: v for k, v in f.items() if k != "people"} for f in inspect_frames(tmp_path / "ds")]


def test_stubs_match_the_module():
    tree = ast.parse(STUBS.read_text())
    # TypedDicts describe the codec's dicts for type checkers; they are not in the module.
    typed_dicts = {n.name for n in tree.body if isinstance(n, ast.ClassDef) and any(getattr(b, "id", "") == "TypedDict" for b in n.bases)}
    names = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))} - typed_dicts
    names |= {n.target.id for n in tree.body if isinstance(n, ast.AnnAssign)}
    public = {n for n in dir(_codec) if not n.startswith("_")}
    assert names == public, (names ^ public)
    for fn in (n for n in tree.body if isinstance(n, ast.FunctionDef)):
        stub_args = [a.arg for a in fn.args.args]
        real = inspect.signature(getattr(_codec, fn.name))
        assert list(real.parameters) == stub_args, fn.name
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Dataset"):
        stub_methods = {f.name: [a.arg for a in f.args.args][1:] for f in cls.body if isinstance(f, ast.FunctionDef) and f.name != "__init__"}
        real = {n for n in dir(_codec.Dataset) if not n.startswith("_") and callable(getattr(_codec.Dataset, n))}
        assert set(stub_methods) == real, set(stub_methods) ^ real
        for name, args in stub_methods.items():
            assert list(inspect.signature(getattr(_codec.Dataset, name)).parameters)[1:] == args, name
    assert _codec.FORMAT_VERSION == "3.1"
    # Every TypedDict field is a key the codec really gives.
    fields = {c.name: {a.target.id for a in c.body if isinstance(a, ast.AnnAssign)} for c in tree.body if isinstance(c, ast.ClassDef) and c.name in typed_dicts}
    decoded = _codec.decode_work_item(_codec.encode_work_item(item()))
    assert set(decoded) == fields["WorkItem"] and set(decoded["camera"]) == fields["CameraModel"]
    assert "salsa_msgs/Pair" in _codec.WORK_RESULT_SCHEMA and json.dumps(_codec.WORK_ITEM_SCHEMA)


def test_the_stubs_typed_dicts_are_generated_from_the_declaration():
    """One declaration (dataset_schema/src/work.rs) gives the Rust structs, the wire format,
    the dict conversion and these stubs: the file holds the generated block as it is."""
    generated = _codec.typed_dict_stubs()
    assert generated.startswith("class CameraModel(TypedDict):") and "class WorkResult(TypedDict):" in generated
    assert generated in STUBS.read_text(), "regenerate the block in _codec.pyi from _codec.typed_dict_stubs():\n" + generated
    # The dicts the codec gives have the stubs' keys, nested ones included.
    decoded = _codec.decode_work_result(_codec.encode_work_result(result()))
    fields = {c.name: [a.target.id for a in c.body if isinstance(a, ast.AnnAssign)] for c in ast.parse(generated).body if isinstance(c, ast.ClassDef)}
    assert list(decoded) == fields["WorkResult"] and list(decoded["pairs"][0]) == fields["Pair"]


def test_the_workers_camera_is_the_declared_one():
    """The workers' `CameraModel` has the declaration's fields in its order, takes a work
    item's camera as it decodes and gives it back; its rotation is salsa's, which must be
    Rz(yaw) Ry(pitch) Rx(roll), multiplied out here with numpy."""
    import dataclasses
    import math

    import numpy as np

    from salsa_workers.relevance import CameraModel

    decoded = _codec.decode_work_item(_codec.encode_work_item(item()))["camera"]
    assert [f.name for f in dataclasses.fields(CameraModel)] == list(decoded)
    cam = CameraModel.from_work_item(decoded)
    back = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cam).items()}
    assert _codec.decode_work_item(_codec.encode_work_item({**item(), "camera": back}))["camera"] == decoded
    with pytest.raises(TypeError, match="focal_mm"):
        CameraModel.from_work_item({**decoded, "focal_mm": 4.0})
    r, p, y = 0.07, -0.31, 1.2
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    rotation = dataclasses.replace(cam, mount_rpy=(r, p, y)).rotation()
    np.testing.assert_allclose(rotation, rz @ ry @ rx, atol=1e-12)


def test_the_workers_people_records_are_the_declared_person():
    """relevance.Decision.to_json is a `salsa_msgs/Person` as the codec declares it: every key,
    none more, and it crosses the codec unchanged (a work result carries it)."""
    from salsa_workers.relevance import Decision

    d = Decision((1.0, 2.0, 30.0, 80.0), 0.9, True, None, ground=(4.0, 0.5), path_distance=0.2, ground_source="lidar",
                 placement="lidar_confirmed", lidar_distance=4.0, camera_distance=4.3, feet_visible=True, contact_px=(15.0, 79.0),
                 contact_source="landmarks",
                 judged=[{"variant": "object/0", "judge": "ssdlite", "role": "detector", "person": False, "score": 0.1}],
                 objects=[{"variant": "object/0", "category": "trash_can", "height_m": 0.9, "height_px": 60.0, "distance_m": 5.2,
                           "source": "renderer"}])
    rejected = Decision((1.0, 2.0, 30.0, 80.0), 0.5, False, "area_small")
    for person in (d, rejected):
        assert list(person.to_json()) == _codec.PERSON_KEYS
    people = [d.to_json(), rejected.to_json()]
    back = _codec.decode_work_result(_codec.encode_work_result({**result(), "people": people}))["people"]
    assert back == people and back[0]["disagreement"] == 0.3 and back[1]["ground"] is None
    # A name the definitions lack is refused, naming the field.
    with pytest.raises(_codec.SchemaError, match="placement"):
        _codec.encode_work_result({**result(), "people": [{**people[0], "placement": "guessed"}]})
    with pytest.raises(KeyError, match="objects"):
        _codec.encode_work_result({**result(), "people": [{k: v for k, v in people[0].items() if k != "objects"}]})
