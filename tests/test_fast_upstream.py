"""``mabench/scenarios/fast.py`` against the highway-env it was checked on.

fast.py copies or re-implements highway-env methods operation for operation (and its filters
rely on the exact geometry of a few more). ``UPSTREAM`` records, for each of them, the sha256 of
its source (``textwrap.dedent(inspect.getsource(...))``) on highway-env 1.12.1, the version
fast.py was checked against (``fast.TESTED_HIGHWAY_ENV``): after an upgrade, a changed method
fails here by name, and fast.py's copy must be re-checked against its new source (then record
the new hash and add the version to ``TESTED_HIGHWAY_ENV``). ``tests/test_fast_equivalence.py``
checks the traffic itself.

Also: an untested installed version warns once and turns the ``fast`` default off.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import pathlib
import re
import textwrap
import warnings

import pytest

import mabench
from mabench.scenarios import fast

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: "module:Class.attribute" (where it is defined) -> (sha256 of its dedented source on
#: highway-env 1.12.1, what in fast.py copies it or relies on it)
UPSTREAM: dict[str, tuple[str, str]] = {
    # closest lane (FastRoadNetwork)
    "highway_env.road.road:RoadNetwork.get_closest_lane_index": (
        "e43c57e45b64b8207ecb7ecc22c65891a596784f4c56e39dc0d40159021fe74f",
        "FastRoadNetwork.get_closest_lane_index (argmin tie rule)",
    ),
    "highway_env.road.road:RoadNetwork.add_lane": (
        "d3dd298031a6cab1c9670ed2d2a2105f884284f3f12b94f85eb712a33952b607",
        "FastRoadNetwork.add_lane (the only way lanes enter the graph: it resets the lane tables)",
    ),
    "highway_env.road.lane:AbstractLane.distance": (
        "dbc7b6cbba54d7fa64344732c211fbaa2f654a03f72b825c09e2eeff3de3d7d1",
        "FastRoadNetwork.get_closest_lane_index (inlined)",
    ),
    "highway_env.road.lane:AbstractLane.distance_with_heading": (
        "bd54934e8b9e10407955639adc762056ae9734cb522b5c44555e66963d2b2f8c",
        "FastRoadNetwork.get_closest_lane_index (inlined), _centreline_box (lower bounds)",
    ),
    "highway_env.road.lane:StraightLane.local_coordinates": (
        "0a024692eb0d68b61103247f542e135be207aad0b54f11c1d5c60834c4e8ad95",
        "FastRoadNetwork.maybe_on_lanes (one matrix product), _centreline_box",
    ),
    "highway_env.road.lane:CircularLane.local_coordinates": (
        "7c2048bf1213c3c018e567435bcb648700082517650e6c63700c8a5f7aa04421",
        "FastRoadNetwork.maybe_on_lanes (|rho - radius|), _centreline_box",
    ),
    "highway_env.road.lane:SineLane.local_coordinates": (
        "d814efd5b517b549d84f387627bd43ec356861b914511439007985ebb5bd0d82",
        "_centreline_box (amplitude margin)",
    ),
    "highway_env.road.lane:StraightLane.width_at": (
        "2fca738e6e58e2767cb225e8717d3a9f3577bef960db7e694f4fe8462d18ae09",
        "FastRoadNetwork.maybe_on_lanes (lane.width / 2)",
    ),
    "highway_env.road.lane:CircularLane.width_at": (
        "2fca738e6e58e2767cb225e8717d3a9f3577bef960db7e694f4fe8462d18ae09",
        "FastRoadNetwork.maybe_on_lanes (lane.width / 2)",
    ),
    "highway_env.road.lane:AbstractLane.on_lane": (
        "0c6559ddb8b6f999da118c2e0ad95277402d690543f28d07f7436a17ad7879f4",
        "FastRoadNetwork.maybe_on_lanes (the on-lane bounds)",
    ),
    # road: collisions, neighbours (FastRoad)
    "highway_env.road.road:Road.act": (
        "30877e92f8a004d2b3a0a4cbf508baad53207c84071d62b0c0b5a7f79f1366b8",
        "FastRoad.act",
    ),
    "highway_env.road.road:Road.step": (
        "9cc0dbfb421aa5ff1157af94fcd62db55362ec56c49c560ce3de08796c04c912",
        "FastRoad.step",
    ),
    "highway_env.vehicle.objects:RoadObject._is_colliding": (
        "d5adcc918d137a8b03511a48bf64b1f4a84cee732c3c103525874ee56fe2b4ed",
        "FastRoad.step (its spherical pre-check, in numpy)",
    ),
    "highway_env.vehicle.objects:RoadObject.handle_collisions": (
        "7ba0f93f875bf2fec2c3760ae91c7e748999c01c825120a0b21f2a0472ec680c",
        "FastRoad.step (a dismissed pair has no effect)",
    ),
    "highway_env.road.road:Road.neighbour_vehicles": (
        "a2599b938a9d7f177e12dd493c189edb05cca5b6fa4a51885fed6adfde014c4f",
        "FastRoad.neighbour_vehicles, FastRoad._on_lane",
    ),
    # regulation (FastRegulatedRoad)
    "highway_env.road.regulation:RegulatedRoad.step": (
        "74fc9cfd170e4841c27c63f226863f9d84774b45cc6c90bdccf5138430ff5a0e",
        "FastRegulatedRoad (calls enforce_road_rules, then FastRoad.step through super())",
    ),
    "highway_env.road.regulation:RegulatedRoad.enforce_road_rules": (
        "8045f6abd8613076ce40b70b9e38dda3ee4cc6618161e9e76b49a8dcd0630b98",
        "FastRegulatedRoad.enforce_road_rules",
    ),
    "highway_env.road.regulation:RegulatedRoad.is_conflict_possible": (
        "285206ae04e86e0f324812265860e7c54fb7a728ed55c4527e45deb5df69c23c",
        "FastRegulatedRoad.enforce_road_rules, _conflict",
    ),
    # predictions
    "highway_env.vehicle.kinematics:Vehicle.predict_trajectory_constant_speed": (
        "cbc7a0fbadcf762c39cfc46d787fd0edec8d72f185d0682885d26c997d217b59",
        "predict_constant_speed",
    ),
    "highway_env.vehicle.kinematics:Vehicle.act": (
        "e4f6146e39225296e8461d31472029b9312c1381bb5a3356eac71e9421d12a62",
        "predict_constant_speed (the copy's act)",
    ),
    "highway_env.vehicle.kinematics:Vehicle.clip_actions": (
        "61abe622ae79210776db4b14f0c0aaf6569ecb1762a6b6f181ab65bbbddaf004",
        "predict_constant_speed (inlined), FastIDMMixin.step (called)",
    ),
    "highway_env.vehicle.kinematics:Vehicle.step": (
        "080e7e5f044a11f5c082682949892605d35175920f008768db041bb7ec977a2a",
        "predict_constant_speed, FastIDMMixin.step",
    ),
    "highway_env.vehicle.kinematics:Vehicle.on_state_update": (
        "f77016c24d321930284177e6fcbecb8fb9fb933501cee16d1ba87fd2099c6982",
        "predict_constant_speed (lane updates do not move the copy), FastRoadNetwork.known_coordinates",
    ),
    "highway_env.vehicle.controller:ControlledVehicle.predict_trajectory_constant_speed": (
        "2d0198f00836bfe9d1cbfb0e404c501ab0566ee17df3b999882786ee31f1e028",
        "_predict_along_route",
    ),
    "highway_env.road.road:RoadNetwork.position_heading_along_route": (
        "6475c7e467c994e88fa7d2eba79ebb933ecb794db175aae414746fe27847cbaf",
        "_predict_along_route",
    ),
    "highway_env.road.lane:StraightLane.position": (
        "3d5dca8eb8e9fe821b3c53a8e5f0558705779006ddf70097663faf1b80f6a216",
        "_predict_along_route (straight lanes, vectorised)",
    ),
    # IDM traffic (FastIDMMixin)
    "highway_env.vehicle.behavior:IDMVehicle.act": (
        "bde3447c7b2d471fbfbd1ca9858f37efad238d102b50ba45eda453353f901648",
        "FastIDMMixin.act",
    ),
    "highway_env.vehicle.behavior:IDMVehicle.step": (
        "e298f61874579ec9a9b05bcf30b7624c82c3ef490c60a16175dde5625c12fa3a",
        "FastIDMMixin.step",
    ),
    "highway_env.vehicle.behavior:IDMVehicle.acceleration": (
        "9d4271a3bab0efe71b00bb38eb2549140505c76540f0298997961ec118f2c54f",
        "FastIDMMixin.acceleration",
    ),
    "highway_env.vehicle.controller:ControlledVehicle.steering_control": (
        "e7c0c1455e4d2619e35cb5d9f54092242ba3a90f656c8200d19048b2d46a62fa",
        "FastIDMMixin.steering_control",
    ),
    "highway_env.vehicle.controller:ControlledVehicle.follow_road": (
        "a8eaaaf2ab37c1e2aee2baacb8b1338005740dae7c6cfa960024853598f17c9f",
        "FastIDMMixin.follow_road",
    ),
    "highway_env.road.lane:AbstractLane.after_end": (
        "376d67c2848a2e0acd9572cb1c7c57592ac7cb26f888a296401834abbba45b46",
        "FastIDMMixin.follow_road (passes the memoised longitudinal coordinate)",
    ),
    "highway_env.vehicle.objects:RoadObject.lane_distance_to": (
        "a582a02e9f8d629a26f4920d391a8456ac492276416e09fcbf453bb87e21a173",
        "FastIDMMixin.lane_distance_to",
    ),
    "highway_env.vehicle.objects:RoadObject.direction": (
        "59424e553b8f0714d310f642cad0fe7b11bebdbecd6faee6763aae87e6a3ddf5",
        "FastIDMMixin.direction",
    ),
    "highway_env.vehicle.kinematics:Vehicle.velocity": (
        "a0d33b8a1425333499045b3b3aed0d8a2682269314ff68d2b1077efc96302e0b",
        "FastIDMMixin.velocity",
    ),
}


def _resolve(name: str):
    """The function behind "module:Class.attribute" (a property's getter, a staticmethod's
    function), looked up as the class would (through its bases)."""
    module, qualname = name.split(":")
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = inspect.getattr_static(obj, part)
    if isinstance(obj, property):
        obj = obj.fget
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    return obj


def _digest(obj) -> str:
    return hashlib.sha256(textwrap.dedent(inspect.getsource(obj)).encode()).hexdigest()


@pytest.mark.parametrize("name", list(UPSTREAM))
def test_upstream_source_unchanged(name):
    expected, counterpart = UPSTREAM[name]
    obj = _resolve(name)
    where = f"{obj.__module__}:{obj.__qualname__}"
    assert where == name, (
        f"highway-env's {name} is now {where} (installed highway-env {fast.installed_highway_env_version()}): "
        f"fast.py's copy ({counterpart}) must be re-checked against it"
    )
    actual = _digest(obj)
    assert actual == expected, (
        f"highway-env's {name} changed (installed highway-env {fast.installed_highway_env_version()}, "
        f"sha256 {actual}, recorded {expected} on {', '.join(fast.TESTED_HIGHWAY_ENV)}): fast.py's copy "
        f"({counterpart}) must be re-checked against it, then record the new hash here and the version "
        "in fast.TESTED_HIGHWAY_ENV"
    )


def _fast_classes() -> list[type]:
    from mabench.scenarios.intersection import FastIntersectionIDM

    return [fast.FastRoadNetwork, fast.FastRoad, fast.FastRegulatedRoad, fast.FastIDMVehicle, FastIntersectionIDM]


def test_every_override_replaces_a_recorded_method():
    """Each method or property fast.py's classes define that shadows one of highway-env's
    (first definition after it in the class's MRO) replaces a method recorded in ``UPSTREAM``;
    e.g. a new ``IDMVehicle.steering_control`` upstream would be shadowed by
    ``FastIDMMixin.steering_control`` (a copy of ``ControlledVehicle``'s) and fails here. Nor
    may a fast class shadow a mabench override (``IntersectionIDM``'s)."""
    problems = []
    for cls in _fast_classes():
        mro = cls.__mro__
        for k, owner in enumerate(mro):
            if owner.__module__ != fast.__name__:
                continue
            for attr, value in vars(owner).items():
                if not (inspect.isfunction(value) or isinstance(value, property)):
                    continue
                replaced = next((base for base in mro[k + 1 :] if attr in vars(base) and base is not object), None)
                if replaced is None or replaced.__module__ == fast.__name__:
                    continue
                name = f"{replaced.__module__}:{replaced.__qualname__}.{attr}"
                if replaced.__module__.startswith("mabench"):
                    problems.append(f"{cls.__name__}: {owner.__name__}.{attr} shadows mabench's {name}")
                elif name not in UPSTREAM:
                    problems.append(
                        f"{cls.__name__}: {owner.__name__}.{attr} replaces highway-env's {name}, "
                        "which fast.py was not checked against (not in UPSTREAM)"
                    )
    assert not problems, "\n".join(problems)


def test_ci_pin_is_a_tested_version():
    pins = re.findall(r"^highway-env==(\S+)$", (ROOT / ".ci" / "constraints.txt").read_text(), re.M)
    assert pins and all(pin in fast.TESTED_HIGHWAY_ENV for pin in pins), (pins, fast.TESTED_HIGHWAY_ENV)


def test_installed_version_is_tested_here():
    # the hashes above were recorded on this version; and on it the fast default stays on
    assert fast.installed_highway_env_version() in fast.TESTED_HIGHWAY_ENV
    assert fast.fast_default() is True


def test_untested_version_warns_once_and_turns_the_fast_default_off(monkeypatch):
    monkeypatch.setattr(fast, "installed_highway_env_version", lambda: "1.12.99")
    monkeypatch.setattr(fast, "_tested", None)  # looked up again; monkeypatch restores the flag
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = mabench.make("intersection-easy")
        assert env.config.fast is False
        env.reset(seed=0)
        assert not isinstance(env.world.road, fast.FastRoad)  # the reference classes
        explicit = mabench.make("intersection-easy", fast=True)
        assert explicit.config.fast is True
        explicit.reset(seed=0)
        assert isinstance(explicit.world.road, fast.FastRegulatedRoad)  # fast path still honoured
        assert mabench.make("merge-easy").config.fast is False
    ours = [w for w in caught if issubclass(w.category, RuntimeWarning) and "highway-env" in str(w.message)]
    assert len(ours) == 1, [str(w.message) for w in ours]
    message = str(ours[0].message)
    assert "1.12.99" in message and "1.12.1" in message and "defaults to False" in message


def test_untested_version_with_explicit_fast_warns_too(monkeypatch):
    monkeypatch.setattr(fast, "installed_highway_env_version", lambda: None)
    monkeypatch.setattr(fast, "_tested", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = mabench.make("intersection-easy", fast=True)
        env.reset(seed=0)
        env.reset(seed=1)
    ours = [w for w in caught if issubclass(w.category, RuntimeWarning) and "highway-env" in str(w.message)]
    assert len(ours) == 1 and "version unknown" in str(ours[0].message), [str(w.message) for w in ours]
    assert env.config.fast is True and isinstance(env.world.road, fast.FastRegulatedRoad)
