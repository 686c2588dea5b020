"""Segment parameters of the 4-link sagittal body model (SPEC §6, paper Table 1).

Segments k = 1..4 are shank (ankle→knee), thigh (knee→hip), pelvis (hip→lumbar L5/S1) and HAT
(lumbar→shoulder). Masses and inertias are of both legs together (the model is sagittal and
symmetric). The centre of mass (CoM) of segment k lies on the segment line at ``com_m[k]`` from
its lower joint; ``inertia_kgm2[k]`` is the moment of inertia about the CoM for rotation in the
sagittal plane (about the medio-lateral axis).

Two sources: the paper's Table 1 (:func:`table1`) and de Leva (1996) scaled to a subject
(:func:`de_leva`); see ``docs/model.md`` for how de Leva's segments map onto these four.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitstand_cli.errors import SitstandError, check_option

__all__ = [
    "SegmentParams",
    "table1",
    "de_leva",
    "PRESETS",
    "segment_params",
    "DE_LEVA_1996",
]


@dataclass(frozen=True)
class SegmentParams:
    """Inertial parameters of the 4 segments (shank, thigh, pelvis, HAT), SI units.

    Attributes
    ----------
    length_m : (4,) segment lengths L_k, m.
    mass_kg : (4,) segment masses M_k (both legs summed), kg.
    com_m : (4,) CoM distance L^G_k from the segment's lower joint along the segment, m.
    inertia_kgm2 : (4,) moment of inertia I_k about the CoM (sagittal-plane rotation), kg m².
    name : where the numbers come from (``"table1"``, ``"de_leva(77.0 kg, male)"`` …).
    """

    length_m: np.ndarray
    mass_kg: np.ndarray
    com_m: np.ndarray
    inertia_kgm2: np.ndarray
    name: str = "custom"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for attr in ("length_m", "mass_kg", "com_m", "inertia_kgm2"):
            value = np.array(getattr(self, attr), dtype=float)
            if value.shape != (4,):
                raise SitstandError(
                    f"segment parameters {self.name!r}: {attr} must have 4 values "
                    f"(shank, thigh, pelvis, HAT), got shape {value.shape}"
                )
            if not np.all(np.isfinite(value)):
                raise SitstandError(f"segment parameters {self.name!r}: {attr} has non-finite values")
            value.setflags(write=False)
            object.__setattr__(self, attr, value)
        if np.any(self.length_m <= 0):
            raise SitstandError(f"segment parameters {self.name!r}: length_m must be > 0, got {self.length_m}")
        if np.any(self.mass_kg < 0):
            raise SitstandError(f"segment parameters {self.name!r}: mass_kg must be ≥ 0, got {self.mass_kg}")
        if np.any(self.inertia_kgm2 < 0):
            raise SitstandError(
                f"segment parameters {self.name!r}: inertia_kgm2 must be ≥ 0, got {self.inertia_kgm2}"
            )

    @property
    def total_mass_kg(self) -> float:
        """Mass of the whole chain (feet excluded), kg."""
        return float(self.mass_kg.sum())

    def as_dict(self) -> dict[str, object]:
        """Plain-Python form for metadata (JSON-friendly)."""
        return {
            "name": self.name,
            "length_m": self.length_m.tolist(),
            "mass_kg": self.mass_kg.tolist(),
            "com_m": self.com_m.tolist(),
            "inertia_kgm2": self.inertia_kgm2.tolist(),
        }


def table1() -> SegmentParams:
    """The paper's Table 1 (SPEC §6): L, M, L^G, I for shank, thigh, pelvis, HAT."""
    return SegmentParams(
        length_m=np.array([0.5, 0.4, 0.1, 0.7]),
        mass_kg=np.array([4.8, 9.6, 17.6, 48.0]),
        com_m=np.array([0.15, 0.16, 0.01, 0.14]),
        inertia_kgm2=np.array([0.04, 0.13, 0.05, 3.55]),
        name="table1",
    )


# de Leva P. (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters.
# J Biomech 29(9):1223-1230, Table 4 (endpoints as in that table; lengths are the table's mean
# segment lengths in mm). Columns: mass fraction of body mass, CoM position as a fraction of the
# segment length from the *first* (proximal / cranial) endpoint, radius of gyration about the
# medio-lateral ("transverse") axis as a fraction of the segment length — the axis of
# sagittal-plane rotation. (Table 4's "sagittal" radius is about the antero-posterior axis.)
#   segment: (endpoints, mass, com_from_first, r_transverse, mean_length_mm)
DE_LEVA_1996: dict[str, dict[str, tuple[str, float, float, float, float]]] = {
    "male": {
        "head": ("VERT-CERV", 0.0694, 0.5002, 0.315, 242.9),
        "upper_trunk": ("CERV-XYPH", 0.1596, 0.5066, 0.320, 170.7),  # UPT
        "middle_trunk": ("XYPH-OMPH", 0.1633, 0.4502, 0.383, 215.5),  # MPT
        "lower_trunk": ("OMPH-MIDH", 0.1117, 0.6115, 0.551, 145.7),  # LPT
        "upper_arm": ("SJC-EJC", 0.0271, 0.5772, 0.269, 281.7),
        "forearm": ("EJC-WJC", 0.0162, 0.4574, 0.265, 268.9),
        "hand": ("WJC-MET3", 0.0061, 0.7900, 0.513, 86.2),
        "thigh": ("HJC-KJC", 0.1416, 0.4095, 0.329, 422.2),
        "shank": ("KJC-LMAL", 0.0433, 0.4459, 0.249, 434.0),
        "foot": ("HEEL-TTIP", 0.0137, 0.4415, 0.245, 258.1),
    },
    "female": {
        "head": ("VERT-CERV", 0.0668, 0.4841, 0.295, 243.7),
        "upper_trunk": ("CERV-XYPH", 0.1545, 0.5050, 0.314, 142.5),
        "middle_trunk": ("XYPH-OMPH", 0.1465, 0.4512, 0.354, 205.3),
        "lower_trunk": ("OMPH-MIDH", 0.1247, 0.4920, 0.402, 181.5),
        "upper_arm": ("SJC-EJC", 0.0255, 0.5754, 0.260, 275.1),
        "forearm": ("EJC-WJC", 0.0138, 0.4559, 0.257, 264.3),
        "hand": ("WJC-MET3", 0.0056, 0.7474, 0.454, 78.0),
        "thigh": ("HJC-KJC", 0.1478, 0.3612, 0.364, 368.5),
        "shank": ("KJC-LMAL", 0.0481, 0.4416, 0.267, 432.3),
        "foot": ("HEEL-TTIP", 0.0129, 0.4014, 0.279, 228.3),
    },
}


def de_leva(body_mass_kg: float, lengths_m, sex: str = "male") -> SegmentParams:
    """Segment parameters from de Leva (1996) Table 4, scaled to a subject.

    Parameters
    ----------
    body_mass_kg : whole-body mass, kg (> 0).
    lengths_m : (4,) measured segment lengths (shank, thigh, pelvis = hip→L5/S1,
        HAT = L5/S1→shoulder), m.
    sex : ``"male"`` or ``"female"`` (which half of Table 4).

    Mapping (documented in docs/model.md):

    * shank = 2 × de Leva shank (KJC→LMAL), CoM measured from the knee → from ankle = (1−c) L;
    * thigh = 2 × de Leva thigh (HJC→KJC), CoM from the hip → from knee = (1−c) L;
    * pelvis = de Leva lower trunk LPT (OMPH→MIDH), its endpoints mapped onto lumbar→hip;
    * HAT = middle trunk MPT + upper trunk UPT + head + 2 arms (upper arm, forearm, hand),
      stacked along the lumbar→shoulder line: MPT from the lumbar point, UPT above it, the head
      above the shoulder (CERV taken as the shoulder level), the arms hanging from the shoulder
      down along the trunk. Positions use de Leva's mean lengths, scaled so that MPT + UPT equals
      the measured HAT length; off-axis offsets are neglected.
    * The feet (2 × 1.37 % male) are not part of the chain (their weight rests on the ground),
      so the chain's mass is 97.26 % (male) / 97.42 % (female) of the body mass.
    """
    check_option("sex", sex, ("male", "female"))
    if not np.isfinite(body_mass_kg) or body_mass_kg <= 0:
        raise SitstandError(f"body_mass_kg must be a positive number, got {body_mass_kg!r}")
    lengths = np.asarray(lengths_m, dtype=float)
    if lengths.shape != (4,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise SitstandError(
            f"lengths_m must be 4 positive segment lengths (shank, thigh, pelvis, HAT) in m, got {lengths_m!r}"
        )
    t = DE_LEVA_1996[sex]
    m_body = float(body_mass_kg)
    mass = np.zeros(4)
    com = np.zeros(4)
    inertia = np.zeros(4)

    # shank and thigh: proximal endpoint is the upper joint; our CoM is measured from the lower.
    for k, key in ((0, "shank"), (1, "thigh")):
        _, frac, c, r, _ = t[key]
        mass[k] = 2.0 * frac * m_body
        com[k] = (1.0 - c) * lengths[k]
        inertia[k] = mass[k] * (r * lengths[k]) ** 2

    # pelvis = LPT, OMPH (cranial, first endpoint) → MIDH (hip); our pelvis runs hip → lumbar.
    _, frac, c, r, _ = t["lower_trunk"]
    mass[2] = frac * m_body
    com[2] = (1.0 - c) * lengths[2]
    inertia[2] = mass[2] * (r * lengths[2]) ** 2

    # HAT: parts along the segment line, distances from the lumbar point in de Leva mm, then
    # scaled by s = L_HAT / (MPT + UPT).
    mpt, upt, head = t["middle_trunk"], t["upper_trunk"], t["head"]
    ua, fa, hand = t["upper_arm"], t["forearm"], t["hand"]
    l_mpt, l_upt = mpt[4], upt[4]
    top = l_mpt + l_upt  # shoulder level (CERV)
    s = lengths[3] / top
    parts = [
        # (mass fraction, CoM distance from lumbar [de Leva mm], length [mm], r fraction, count)
        (mpt[1], (1.0 - mpt[2]) * l_mpt, l_mpt, mpt[3], 1),  # CoM from XYPH (top) → from bottom
        (upt[1], l_mpt + (1.0 - upt[2]) * l_upt, l_upt, upt[3], 1),
        (head[1], top + (1.0 - head[2]) * head[4], head[4], head[3], 1),  # CERV→VERT upwards
        (ua[1], top - ua[2] * ua[4], ua[4], ua[3], 2),  # hanging from the shoulder
        (fa[1], top - ua[4] - fa[2] * fa[4], fa[4], fa[3], 2),
        (hand[1], top - ua[4] - fa[4] - hand[2] * hand[4], hand[4], hand[3], 2),
    ]
    m_parts = np.array([p[0] * p[4] * m_body for p in parts])
    d_parts = np.array([p[1] * s for p in parts])
    i_parts = np.array([mp * (p[3] * p[2] * s) ** 2 for mp, p in zip(m_parts, parts)])
    mass[3] = m_parts.sum()
    com[3] = float(m_parts @ d_parts / mass[3])
    inertia[3] = float(i_parts.sum() + m_parts @ (d_parts - com[3]) ** 2)

    return SegmentParams(
        length_m=lengths,
        mass_kg=mass,
        com_m=com,
        inertia_kgm2=inertia,
        name=f"de_leva({m_body:g} kg, {sex})",
        notes=("de Leva 1996 Table 4; feet excluded from the chain",),
    )


#: Named presets. Presets that need subject data take (body_mass_kg, lengths_m).
PRESETS = {
    "table1": table1,
    "de_leva": de_leva,
    "de_leva_male": lambda body_mass_kg, lengths_m: de_leva(body_mass_kg, lengths_m, "male"),
    "de_leva_female": lambda body_mass_kg, lengths_m: de_leva(body_mass_kg, lengths_m, "female"),
}


def segment_params(preset: str = "table1", body_mass_kg: float | None = None, lengths_m=None) -> SegmentParams:
    """Segment parameters by preset name.

    ``"table1"`` takes no subject data; ``"de_leva"`` / ``"de_leva_male"`` / ``"de_leva_female"``
    need ``body_mass_kg`` (kg) and ``lengths_m`` (4 segment lengths, m).
    """
    check_option("segment preset", preset, PRESETS)
    if preset == "table1":
        return table1()
    if body_mass_kg is None or lengths_m is None:
        raise SitstandError(f"segment preset {preset!r} needs body_mass_kg and lengths_m (4 segment lengths)")
    return PRESETS[preset](body_mass_kg, lengths_m)
