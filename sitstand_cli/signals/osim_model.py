"""Marker positions of an OpenSim model (``.osim``) at given coordinates: the forward kinematics
that turns an IK result back into the model's own markers (docs/filtering_and_phases.md §2.2).

Why: an IK coordinate (``knee_angle_r``) is the angle of the model's joint, our θ (SPEC §3) the
angle between lines through marker mid-points. Placing the model's markers at the IK pose and
computing θ from them as from measured markers expresses the lab's reference in our definition,
with the model's own geometry — where its markers sit relative to its joints (they are fitted to
the subject when the model is scaled) — and nothing fitted to the trial being compared.

What is read (OpenSim 4 format, the subset of the gait models): the ``JointSet`` joints on the
path from ground to the markers' bodies — ``CustomJoint`` (a ``SpatialTransform`` of three
rotations, each about its axis after the previous ones, body-fixed, then three translations
along the parent frame's axes; OpenSim's convention), ``PinJoint`` (rotation about the joint
frames' z), ``WeldJoint`` — with their ``PhysicalOffsetFrame`` s (translation, body-fixed x-y-z
orientation); transform functions ``LinearFunction``, ``Constant``, ``PolynomialFunction`` and
``MultiplierFunction``; the ``MarkerSet``. Anything else on the path is refused naming it. The
result is in the model's ground frame (OpenSim's: y up). Vectorised over samples.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SitstandError

__all__ = ["OsimModel", "read_osim"]

Function = Callable[[np.ndarray], np.ndarray]


def _floats(text: str | None, where: str, n: int | None = None) -> np.ndarray:
    try:
        v = np.array([float(x) for x in (text or "").split()], float)
    except ValueError:
        raise SitstandError(f"{where}: expected numbers, found {text!r}") from None
    if n is not None and v.size != n:
        raise SitstandError(f"{where}: expected {n} numbers, found {v.size}")
    return v


def _rot(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations by ``angle`` (T,) about the unit ``axis`` (3,) (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def _xyz_body_fixed(angles: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a frame-fixed x-y-z sequence (OpenSim's ``orientation``)."""
    r = np.eye(3)
    for axis, angle in zip(np.eye(3), angles):
        r = r @ _rot(axis, np.array([angle]))[0]
    return r


def _function(elem: ET.Element, where: str) -> Function:
    kind = elem.tag
    if kind == "LinearFunction":
        slope, intercept = _floats(elem.findtext("coefficients"), where, 2)
        return lambda q: slope * q + intercept
    if kind == "Constant":
        value = float(elem.findtext("value", "0"))
        return lambda q: np.full_like(q, value)
    if kind == "PolynomialFunction":
        coeffs = _floats(elem.findtext("coefficients"), where)
        return lambda q: np.polyval(coeffs, q)
    if kind == "MultiplierFunction":
        inner = next(iter(elem.find("function") or []), None)
        if inner is None:
            raise SitstandError(f"{where}: MultiplierFunction without a function")
        f, scale = _function(inner, where), float(elem.findtext("scale", "1"))
        return lambda q: scale * f(q)
    raise SitstandError(f"{where}: transform function {kind} is not supported (Linear, Constant, "
                        "Polynomial, Multiplier are)")


@dataclass(frozen=True)
class _Axis:
    coordinate: str | None
    axis: np.ndarray
    function: Function

    def value(self, coords: Mapping[str, np.ndarray], n: int) -> np.ndarray:
        if self.coordinate is None:
            return self.function(np.zeros(n))
        if self.coordinate not in coords:
            raise SitstandError(f"coordinate {self.coordinate} is needed by the model and missing from the IK")
        return self.function(np.asarray(coords[self.coordinate], float))


@dataclass(frozen=True)
class _Joint:
    name: str
    parent_body: str
    child_body: str
    parent_frame: tuple[np.ndarray, np.ndarray]   # (R, p) of the parent offset frame in the parent body
    child_frame: tuple[np.ndarray, np.ndarray]
    rotations: tuple[_Axis, ...]
    translations: tuple[_Axis, ...]

    def child_in_parent(self, coords: Mapping[str, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
        """(R (T,3,3), p (T,3)) of the child body's frame in the parent body's frame."""
        r = np.broadcast_to(np.eye(3), (n, 3, 3))
        for ax in self.rotations:
            r = r @ _rot(ax.axis, ax.value(coords, n))
        p = np.zeros((n, 3))
        for ax in self.translations:
            p = p + ax.value(coords, n)[:, None] * (ax.axis / np.linalg.norm(ax.axis))
        rf, pf = self.parent_frame
        rc, pc = self.child_frame
        # X_PB = X_PF · X_FM(q) · X_BM⁻¹ ; X_BM⁻¹ = (rcᵀ, −rcᵀ pc)
        r_fm_inv = r @ rc.T
        r_pb = rf @ r_fm_inv
        p_pb = pf + np.einsum("ij,tj->ti", rf, p - np.einsum("tij,j->ti", r_fm_inv, pc))
        return r_pb, p_pb


@dataclass(frozen=True)
class OsimModel:
    """The joints (child body → joint), markers (name → (body, location)) and joints of other
    types (child body → name) of an ``.osim``."""

    path: Path
    joints: dict[str, _Joint]
    markers: dict[str, tuple[str, np.ndarray]]
    unsupported: dict[str, str]

    @property
    def coordinates(self) -> set[str]:
        """Every coordinate a joint's transform uses."""
        return {ax.coordinate for j in self.joints.values() for ax in j.rotations + j.translations if ax.coordinate}

    @property
    def rotational(self) -> set[str]:
        """The coordinates of a rotation (radians; the others translate, metres)."""
        return {ax.coordinate for j in self.joints.values() for ax in j.rotations if ax.coordinate}

    def marker_positions(self, coords: Mapping[str, np.ndarray], names: list[str]) -> dict[str, np.ndarray]:
        """Markers ``names`` (T, 3) in ground (the model's axes, y up) at the coordinates
        ``coords`` (name → (T,) values: rad for rotations, m for translations)."""
        n = len(next(iter(coords.values())))
        cache: dict[str, tuple[np.ndarray, np.ndarray]] = {"ground": (np.broadcast_to(np.eye(3), (n, 3, 3)), np.zeros((n, 3)))}

        def pose(body: str, depth: int = 0) -> tuple[np.ndarray, np.ndarray]:
            if body in cache:
                return cache[body]
            if body in self.unsupported:
                raise SitstandError(f"{self.path}: joint {self.unsupported[body]} is not supported (CustomJoint, "
                                    "PinJoint, WeldJoint are)")
            if body not in self.joints or depth > 64:
                raise SitstandError(f"{self.path}: body {body} is not connected to ground by a joint")
            j = self.joints[body]
            r_g, p_g = pose(j.parent_body, depth + 1)
            r_pb, p_pb = j.child_in_parent(coords, n)
            cache[body] = (r_g @ r_pb, p_g + np.einsum("tij,tj->ti", r_g, p_pb))
            return cache[body]

        out = {}
        for name in names:
            if name not in self.markers:
                raise SitstandError(f"{self.path}: no marker {name} in the model's MarkerSet")
            body, loc = self.markers[name]
            r, p = pose(body)
            out[name] = p + np.einsum("tij,j->ti", r, loc)
        return out


def _body_name(path: str) -> str:
    return path.rstrip("/").split("/")[-1]


def read_osim(path: str | Path) -> OsimModel:
    """Parse the joints and markers of an OpenSim model file (see the module's docstring)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SitstandError(f"{path}: not a readable OpenSim model ({exc})") from None
    model = root.find("Model")
    if model is None:
        raise SitstandError(f"{path}: no <Model> element: not an OpenSim 4 model file")
    joints: dict[str, _Joint] = {}
    unsupported: dict[str, str] = {}
    for j in model.findall("./JointSet/objects/*"):
        name = j.get("name", "?")
        where = f"{path}: joint {name}"
        frames = {}
        for f in j.findall("./frames/PhysicalOffsetFrame"):
            frames[f.get("name")] = (_body_name(f.findtext("socket_parent", "")),
                                     _xyz_body_fixed(_floats(f.findtext("orientation", "0 0 0"), where, 3)),
                                     _floats(f.findtext("translation", "0 0 0"), where, 3))

        def frame(socket: str) -> tuple[str, np.ndarray, np.ndarray]:
            ref = j.findtext(socket, "")
            if ref in frames:
                return frames[ref]
            return _body_name(ref), np.eye(3), np.zeros(3)   # a body (or ground) itself

        pbody, rp, pp = frame("socket_parent_frame")
        cbody, rc, pc = frame("socket_child_frame")
        if j.tag == "CustomJoint":
            axes = {}
            for ax in j.findall("./SpatialTransform/TransformAxis"):
                fn = next((c for c in ax if c.tag not in ("coordinates", "axis")), None)
                if fn is None:
                    raise SitstandError(f"{where}: TransformAxis {ax.get('name')} has no function")
                coord = (ax.findtext("coordinates") or "").split()
                axes[ax.get("name")] = _Axis(coord[0] if coord else None, _floats(ax.findtext("axis"), where, 3),
                                             _function(fn, f"{where} {ax.get('name')}"))
            rot = tuple(axes[k] for k in ("rotation1", "rotation2", "rotation3") if k in axes)
            tra = tuple(axes[k] for k in ("translation1", "translation2", "translation3") if k in axes)
        elif j.tag == "PinJoint":
            coord = j.find("./coordinates/Coordinate")
            rot = (_Axis(coord.get("name") if coord is not None else None, np.array([0.0, 0.0, 1.0]), lambda q: q),)
            tra = ()
        elif j.tag == "WeldJoint":
            rot, tra = (), ()
        else:
            unsupported[cbody] = f"{name} ({j.tag})"   # refused only where a marker needs it
            continue
        joints[cbody] = _Joint(name, pbody, cbody, (rp, pp), (rc, pc), rot, tra)
    markers = {}
    for m in model.findall("./MarkerSet/objects/Marker"):
        where = f"{path}: marker {m.get('name')}"
        markers[m.get("name")] = (_body_name(m.findtext("socket_parent_frame", "")),
                                  _floats(m.findtext("location"), where, 3))
    return OsimModel(path, joints, markers, unsupported)
