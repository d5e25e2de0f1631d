"""Room files (TOML): the layout's conventions, round trips, and errors that name the field."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest
import tomli_w

from roverbed._validate import InputError
from roverbed.igps.room import default_room, load_room, room_from_dict, room_to_toml

VALID = {
    "name": "lab",
    "floor": {"x": [-1.0, 12.0], "y": [0.0, 9.5]},
    "transmitter": [
        {"id": 1, "x": 0.0, "y": 0.0, "z": 2.0, "spin_hz": 40.0},
        {"id": 7, "x": 11.5, "y": -0.25, "z": 2.75, "rx_deg": 12.0, "ry_deg": -20.0, "rz_deg": 135.0,
         "spin_hz": 43.5},
        {"id": 3, "x": 5, "y": 9, "z": 3, "rx_deg": 180.0, "ry_deg": 0.0, "rz_deg": -90.0, "spin_hz": 47,
         "fans": [{"slant_deg": -25.0, "conical_deg": 3.0, "offset_deg": 5.0},
                  {"slant_deg": 35.0, "conical_deg": -2.0, "offset_deg": 92.5}]},
    ],
}


def _write(tmp_path, data, name="lab.toml"):
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def test_loaded_room_follows_the_documented_conventions(tmp_path, truth):
    room = load_room(_write(tmp_path, VALID))
    assert room.name == "lab" and len(room) == 3
    assert room.floor == ((-1.0, 12.0), (0.0, 9.5))
    np.testing.assert_array_equal(room.ids, [1, 7, 3])
    np.testing.assert_array_equal(room.spin_hz, [40.0, 43.5, 47.0])
    for i, tx in enumerate(VALID["transmitter"]):
        np.testing.assert_array_equal(room.positions[i], truth.position(tx))
        Q = truth.pose_matrix(tx)
        np.testing.assert_allclose(room.matrices[i], Q, atol=1e-15)
        np.testing.assert_allclose(room.spin_axes[i], Q[:, 2], atol=1e-15)
        n0, f0 = truth.fan_vectors(tx)
        np.testing.assert_allclose(room.normals0[i], n0, atol=1e-15)
        np.testing.assert_allclose(room.rays0[i], f0, atol=1e-15)
    # the default fans: slanted ±30° from the spin axis, the second a quarter turn round the head
    n0 = room.normals0[0]
    np.testing.assert_allclose(np.degrees(np.arccos(np.abs(n0[:, 2]))), [60.0, 60.0], atol=1e-12)
    assert n0[0, 2] > 0 > n0[1, 2]
    np.testing.assert_allclose(room.rays0[0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-15)
    assert room.index_of(7) == 1
    # the arrays the kernels read cannot be changed behind the room's back
    with pytest.raises(ValueError):
        room.positions[0, 0] = 1.0


def test_name_defaults_to_the_file_stem(tmp_path):
    data = copy.deepcopy(VALID)
    del data["name"], data["floor"]
    room = load_room(_write(tmp_path, data, "east-wing.toml"))
    assert room.name == "east-wing" and room.floor is None


def test_default_room_is_the_thesis_layout():
    room = default_room()
    assert len(room) == 2 and load_room(None) == room
    d = room.positions[1] - room.positions[0]
    np.testing.assert_allclose(d, [10.0, 0.0, 0.0])  # second transmitter on the x axis (thesis 1.1.2)
    np.testing.assert_allclose(room.spin_axes, [[0, 0, 1], [0, 0, 1]], atol=1e-15)  # spin axes vertical
    assert room.floor is not None
    (x0, x1), (y0, y1) = room.floor
    assert math.isclose(x1 - x0, 18.0) and math.isclose(y1 - y0, 18.0)  # 18 m × 18 m
    assert room.spin_hz[0] != room.spin_hz[1]


def _assert_same_room(a, b, tol):
    assert a.name == b.name and a.floor == b.floor and len(a) == len(b)
    for ta, tb in zip(a.transmitters, b.transmitters):
        assert ta.id == tb.id
        np.testing.assert_allclose(ta.position, tb.position, rtol=tol, atol=tol)
        np.testing.assert_allclose(ta.rotation, tb.rotation, rtol=tol, atol=tol)
        assert math.isclose(ta.spin_hz, tb.spin_hz, rel_tol=tol)
        for fa, fb in zip(ta.fans, tb.fans):
            np.testing.assert_allclose([fa.slant, fa.conical, fa.offset], [fb.slant, fb.conical, fb.offset],
                                       rtol=tol, atol=tol)
    for attr in ("positions", "matrices", "normals0", "rays0", "spin_hz"):
        np.testing.assert_allclose(getattr(a, attr), getattr(b, attr), rtol=tol, atol=tol)
    np.testing.assert_array_equal(a.ids, b.ids)


def test_room_to_toml_round_trips(tmp_path, truth):
    """Rooms read from files come back identical; arbitrary-precision rooms to the 12 significant digits
    room_to_toml writes (degrees), i.e. within ~1e-11 rad."""
    for k, room in enumerate([load_room(_write(tmp_path, VALID)), default_room()]):
        path = tmp_path / f"round{k}.toml"
        path.write_text(room_to_toml(room), encoding="utf-8")
        back = load_room(path)
        assert back == room
        _assert_same_room(back, room, tol=0.0)
    rng = np.random.default_rng(7)
    random = {"name": "random", "transmitter": [truth.random_tx_dict(rng, i, 30.0 + 3.3 * i, random_fans=True)
                                                  for i in range(5)]}
    room = room_from_dict(random)
    path = tmp_path / "random.toml"
    path.write_text(room_to_toml(room), encoding="utf-8")
    _assert_same_room(load_room(path), room, tol=1e-11)


@pytest.mark.parametrize("edit, pattern", [
    # missing fields
    (lambda d: d["transmitter"][1].pop("spin_hz"), r"lab\.toml: transmitter\[1\] \(id 7\): missing field 'spin_hz'"),
    (lambda d: d["transmitter"][0].pop("id"), r"transmitter\[0\]: missing field 'id'"),
    (lambda d: d.pop("transmitter"), r"lab\.toml: missing field 'transmitter'"),
    (lambda d: d["floor"].pop("y"), r"floor: missing field 'y'"),
    (lambda d: d["transmitter"][2]["fans"][1].pop("slant_deg"), r"fans\[1\]: missing field 'slant_deg'"),
    # unknown fields, with a suggestion
    (lambda d: d["transmitter"][0].update(spin_hx=d["transmitter"][0].pop("spin_hz")),
     r"transmitter\[0\] \(id 1\): unknown field 'spin_hx' \(did you mean 'spin_hz'\?\)"),
    (lambda d: d.update(transmiter=d.pop("transmitter")), r"unknown field 'transmiter' \(did you mean 'transmitter'\?\)"),
    (lambda d: d["transmitter"][2]["fans"][0].update(slant=1.0), r"fans\[0\]: unknown field 'slant' "
                                                                   r"\(did you mean 'slant_deg'\?\)"),
    (lambda d: d["transmitter"][1].update(ry_dg=1.0), r"transmitter\[1\] \(id 7\): unknown field 'ry_dg' "
                                                   r"\(did you mean 'ry_deg'\?\)"),
    (lambda d: d.update(colour="red"), r"unknown field 'colour'$"),
    # wrong types
    (lambda d: d["transmitter"][1].update(x="11.5"), r"\(id 7\)\.x: expected a number, got '11\.5'"),
    (lambda d: d["transmitter"][1].update(z=True), r"\(id 7\)\.z: expected a number, got True"),
    (lambda d: d["transmitter"][0].update(id=1.5), r"transmitter\[0\]\.id: expected an integer, got 1\.5"),
    (lambda d: d.update(name=3), r"lab\.toml: name: expected a string, got 3"),
    (lambda d: d.update(transmitter={"id": 1}), r"transmitter: expected a list, got \{'id': 1\}"),
    (lambda d: d.update(floor=[0, 1]), r"floor: expected a table"),
    (lambda d: d["floor"].update(x=[12.0, -1.0]), r"floor\.x: expected \[low, high\] with low < high"),
    (lambda d: d["floor"].update(y=[0.0, 1.0, 2.0]), r"floor\.y: expected a list of 2 numbers"),
    (lambda d: d["transmitter"][2].update(fans=[{"slant_deg": 30.0}]), r"\(id 3\)\.fans: expected a list of 2 items"),
    # out of range
    (lambda d: d["transmitter"][1].update(spin_hz=0.5), r"\(id 7\)\.spin_hz: 0\.5 is out of range \[1, 1000\]"),
    (lambda d: d["transmitter"][1].update(rz_deg=400.0), r"\(id 7\)\.rz_deg: 400 is out of range"),
    (lambda d: d["transmitter"][1].update(y=2e4), r"\(id 7\)\.y: 20000 is out of range"),
    (lambda d: d["transmitter"][0].update(id=-2), r"transmitter\[0\]\.id: -2 is out of range"),
    (lambda d: d["transmitter"][2]["fans"][0].update(slant_deg=-85.0), r"fans\[0\]\.slant_deg: -85 is out of range"),
    (lambda d: d["transmitter"][2]["fans"][0].update(slant_deg=0.5), r"fans\[0\]\.slant_deg: 0\.5 is too close to 0"),
    (lambda d: d["transmitter"][2]["fans"][1].update(conical_deg=12.0), r"fans\[1\]\.conical_deg: 12 is out of range"),
    # the layout as a whole
    (lambda d: d["transmitter"][2].update(id=1), r"ids must be distinct, got \[1, 7, 1\]"),
    (lambda d: d["transmitter"][2].update(spin_hz=40.0), r"transmitters 1 and 3 spin at the same rate \(40 Hz\)"),
    (lambda d: d.update(transmitter=d["transmitter"][:1]), r"needs at least 2 transmitters, has 1"),
    (lambda d: d.update(transmitter=[]), r"needs at least 2 transmitters, has 0"),
    (lambda d: d["transmitter"][2]["fans"][0].update(slant_deg=25.0), r"\(id 3\)\.fans: the two fans must slant to "
                                                                       r"opposite sides"),
])
def test_bad_room_files_name_the_field(tmp_path, edit, pattern):
    data = copy.deepcopy(VALID)
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(InputError, match=pattern) as info:
        load_room(path)
    assert str(path) in str(info.value) or "room 'lab'" in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file_and_invalid_toml(tmp_path):
    missing = tmp_path / "nowhere.toml"
    with pytest.raises(InputError, match=re.escape(f"{missing}: no such room file")):
        load_room(missing)
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[transmitter]]\nid = \n", encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(f"{bad}: not valid TOML") + r".*line 3"):
        load_room(bad)
    with pytest.raises(InputError, match=re.escape(f"{tmp_path}: not a regular file (a room file must be one)")):
        load_room(tmp_path)   # a directory
    with pytest.raises(InputError, match=re.escape("/dev/zero: not a regular file")):
        load_room("/dev/zero")   # a device: never read (it has no end)
    with pytest.raises(InputError, match=r"room 'lab' has no transmitter 5 \(it has 1, 7, 3\)"):
        load_room(_write(tmp_path, VALID)).index_of(5)


def test_input_error_is_a_value_error():
    assert issubclass(InputError, ValueError)
