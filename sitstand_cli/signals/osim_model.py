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
orientation); transform functions ``LinearFunction``, ``Constant``, ``PolynomialFunction``,
``SimmSpline`` and ``MultiplierFunction``; the ``MarkerSet``. Anything else is refused, naming
it, where a marker's pose needs it. The result is in the model's ground frame (OpenSim's: y up).
Vectorised over samples.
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


def _simm_spline(x: np.ndarray, y: np.ndarray, where: str) -> Function:
    """OpenSim's ``SimmSpline``: the cubic spline of Forsythe, Malcolm & Moler (1977) — its end
    conditions match the third derivative of the cubic through the first (last) four points —
    linear below 3 points, extended linearly with the end slopes outside the knots."""
    n = x.size
    if n < 2 or y.size != n or np.any(np.diff(x) <= 0):
        raise SitstandError(f"{where}: SimmSpline needs ≥ 2 increasing x with as many y (found {x.size}, {y.size})")
    b, c, d = np.zeros(n), np.zeros(n), np.zeros(n)
    if n < 3:
        b[:] = (y[1] - y[0]) / (x[1] - x[0])
    else:
        m = n - 1
        d[0] = x[1] - x[0]
        c[1] = (y[1] - y[0]) / d[0]
        for i in range(1, m):
            d[i] = x[i + 1] - x[i]
            b[i] = 2.0 * (d[i - 1] + d[i])
            c[i + 1] = (y[i + 1] - y[i]) / d[i]
            c[i] = c[i + 1] - c[i]
        b[0], b[m] = -d[0], -d[m - 1]
        c[0] = c[m] = 0.0
        if n > 3:
            c[0] = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0])
            c[m] = c[m - 1] / (x[m] - x[m - 2]) - c[m - 2] / (x[m - 1] - x[m - 3])
            c[0] = c[0] * d[0] ** 2 / (x[3] - x[0])
            c[m] = -c[m] * d[m - 1] ** 2 / (x[m] - x[m - 3])
        for i in range(1, n):
            t = d[i - 1] / b[i - 1]
            b[i] -= t * d[i - 1]
            c[i] -= t * c[i - 1]
        c[m] /= b[m]
        for i in range(m - 1, -1, -1):
            c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
        b[m] = (y[m] - y[m - 1]) / d[m - 1] + d[m - 1] * (c[m - 1] + 2.0 * c[m])
        for i in range(m):
            b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
            d[i] = (c[i + 1] - c[i]) / d[i]
            c[i] = 3.0 * c[i]
        c[m], d[m] = 3.0 * c[m], d[m - 1]

    def value(q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, float)
        i = np.clip(np.searchsorted(x, q, side="right") - 1, 0, n - 1)
        dx = q - x[i]
        inside = y[i] + dx * (b[i] + dx * (c[i] + dx * d[i]))
        return np.where(q < x[0], y[0] + (q - x[0]) * b[0], np.where(q > x[-1], y[-1] + (q - x[-1]) * b[-1], inside))

    return value


def _function(elem: ET.Element, where: str) -> Function:
    """The transform function ``elem`` as a vectorised callable; a kind not read here becomes a
    callable that refuses, naming it, when a marker's pose needs it (so a model whose other
    joints use other functions still reads)."""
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
    if kind == "SimmSpline":
        return _simm_spline(_floats(elem.findtext("x"), where), _floats(elem.findtext("y"), where), where)
    if kind == "MultiplierFunction":
        holder = elem.find("function")
        inner = next(iter(holder), None) if holder is not None else None
        if inner is None:
            raise SitstandError(f"{where}: MultiplierFunction without a function")
        f, scale = _function(inner, where), float(elem.findtext("scale", "1"))
        return lambda q: scale * f(q)

    def refuse(q: np.ndarray) -> np.ndarray:
        raise SitstandError(f"{where}: transform function {kind} is not supported (LinearFunction, Constant, "
                            "PolynomialFunction, SimmSpline, MultiplierFunction are)")

    return refuse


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
                if len(coord) > 1:
                    raise SitstandError(f"{where}: TransformAxis {ax.get('name')} of several coordinates "
                                        f"{coord} is not supported")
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
