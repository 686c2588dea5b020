#!/usr/bin/env python
"""Derive the default muscle parameters (sitstand_cli/data/muscles_default.toml).

Lower-limb muscles and the erector spinae come from OpenSim's Gait 2392 model
(gait2392_thelen2003muscle.osim, Delp et al. 1990 / Anderson & Pandy 1999 geometry) at the
upright pose (every coordinate 0), right side, with OpenSim 4.6:

* F^max  = Σ max isometric force of the sub-muscles, × 2 for both legs (both sides for ES);
* r_k    = force-weighted mean of the sub-muscles' moment arms about ankle_angle_r,
           knee_angle_r, hip_flexion_r and lumbar_extension, converted to SPEC §7 signs;
* l^o    = force-weighted mean musculotendon length (Muscle.getLength) at the upright pose.

Sign conversion (SPEC θ up ↔ OpenSim coordinate):
  θ1 up = plantarflexion      ← ankle_angle positive = dorsiflexion        → r1 = −r_osim
  θ2 up = knee flexion        ← knee_angle negative in flexion             → r2 = −r_osim
  θ3 up = hip extension       ← hip_flexion positive = flexion             → r3 = −r_osim
  θ4 up = lumbar extension    ← lumbar_extension positive = extension      → r4 = +r_osim
and every sign is asserted against anatomy before the file is written.

RA and LD are not in Gait 2392; their numbers are from the literature (see LITERATURE below).

Usage:  python scripts/derive_muscle_params.py [--osim PATH] [--out PATH] [--check]
(--check compares with the existing file instead of writing it.) OpenSim is needed only here.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OSIM = ROOT.parent / "shared" / "data" / "models" / "gait2392_thelen2003muscle.osim"
DEFAULT_OUT = ROOT / "sitstand_cli" / "data" / "muscles_default.toml"

MUSCLES = ("TA", "GAS", "SOL", "RF", "VAS", "BFL", "BFS", "GMA", "SAR", "RA", "ES", "LD", "IL")

#: sitstand muscle → Gait 2392 sub-muscles (right side)
AGGREGATE = {
    "TA": ("tib_ant_r",),
    "GAS": ("med_gas_r", "lat_gas_r"),
    "SOL": ("soleus_r",),
    "RF": ("rect_fem_r",),
    "VAS": ("vas_int_r", "vas_lat_r", "vas_med_r"),
    "BFL": ("bifemlh_r",),
    "BFS": ("bifemsh_r",),
    "GMA": ("glut_max1_r", "glut_max2_r", "glut_max3_r"),
    "SAR": ("sar_r",),
    "ES": ("ercspn_r",),
    "IL": ("iliacus_r", "psoas_r"),
}

#: OpenSim coordinate and the factor turning its moment arm into SPEC §7's r_k
COORDS = (
    ("ankle_angle_r", -1.0),
    ("knee_angle_r", -1.0),
    ("hip_flexion_r", -1.0),
    ("lumbar_extension", +1.0),
)

#: (joint index, sign) that anatomy requires: +1 → r > 0, −1 → r < 0 (SPEC §7, brief)
ANATOMY = {
    "TA": [(0, -1)],
    "SOL": [(0, +1)],
    "GAS": [(0, +1), (1, +1)],
    "VAS": [(1, -1)],
    "RF": [(1, -1), (2, -1)],
    "BFL": [(1, +1), (2, +1)],
    "BFS": [(1, +1)],
    "GMA": [(2, +1)],
    "SAR": [(2, -1)],
    "IL": [(2, -1)],
    "ES": [(3, +1)],
    "RA": [(3, -1)],
    "LD": [(3, +1)],
}

#: Muscles not in Gait 2392. Per side values, summed over both sides below.
#: Approximate literature values: F^max = PCSA × 46 N/cm² (the specific tension used by
#: Bogduk et al. 1992 and Christophy et al. 2012), moment arms about L5/S1 in the sagittal plane.
LITERATURE = {
    "RA": {
        "fmax_per_side_n": 6.0 * 46.0,  # PCSA ≈ 6 cm² per side
        "length_m": 0.30,
        "lumbar_moment_arm_m": -0.08,
        "source": (
            "literature (not in Gait 2392): PCSA ~6 cm2 per side at the lower lumbar levels "
            "(McGill, Patt & Norman 1988, J Biomech 21:329-341) x 46 N/cm2 (Bogduk, Macintosh & "
            "Pearcy 1992, Spine 17:897-913; Christophy et al. 2012, Biomech Model Mechanobiol "
            "11:19-34), x 2 sides; moment arm ~8 cm anterior of the lumbosacral disc (McGill & "
            "Norman 1986, Spine 11:666-678; McGill et al. 1988); length pubis-to-costal-cartilage "
            "~0.30 m (anatomical estimate). Approximate; check against the cited tables."
        ),
    },
    "LD": {
        "fmax_per_side_n": 12.0 * 46.0,  # whole-muscle PCSA ≈ 12 cm² per side
        "length_m": 0.35,
        "lumbar_moment_arm_m": 0.02,
        "source": (
            "literature (not in Gait 2392): whole-muscle PCSA ~12 cm2 per side x 46 N/cm2, x 2 "
            "sides; sagittal moment arm about L5/S1 small (~2 cm): Bogduk, Johnson & Spalding "
            "1998 (Clin Biomech 13:377-385) found latissimus dorsi contributes little to lumbar "
            "extension (its fibres run mostly lateral/oblique to the humerus); length "
            "iliac-crest/thoracolumbar-fascia to humerus ~0.35 m (anatomical estimate). "
            "Approximate; check against the cited tables."
        ),
    },
}


def derive(osim_path: Path) -> dict[str, dict]:
    """Parameters per sitstand muscle: fmax_n, length_m, moment_arm_m [4], source, detail."""
    import opensim  # noqa: PLC0415  (only here)

    model = opensim.Model(str(osim_path))
    state = model.initSystem()
    coords = model.getCoordinateSet()
    for i in range(coords.getSize()):
        c = coords.get(i)
        if c.getMotionType() == 1:  # Rotational: upright standing = all rotations 0
            c.setValue(state, 0.0, False)
    model.assemble(state)
    model.realizePosition(state)
    muscles = model.getMuscles()
    out: dict[str, dict] = {}
    for name, subs in AGGREGATE.items():
        f_sub, l_sub, r_sub = [], [], []
        for sub in subs:
            mu = muscles.get(sub)
            f_sub.append(mu.getMaxIsometricForce())
            l_sub.append(mu.getLength(state))
            r_sub.append([
                sign * mu.computeMomentArm(state, coords.get(cname)) for cname, sign in COORDS
            ])
        f_tot = sum(f_sub)
        length = sum(f * l for f, l in zip(f_sub, l_sub)) / f_tot
        arms = [sum(f * r[k] for f, r in zip(f_sub, r_sub)) / f_tot for k in range(4)]
        detail = ", ".join(
            f"{s} {f:g} N, l {l:.4f} m, r [{', '.join(f'{x:+.4f}' for x in r)}]"
            for s, f, l, r in zip(subs, f_sub, l_sub, r_sub)
        )
        out[name] = {
            "fmax_n": 2.0 * f_tot,
            "length_m": length,
            "moment_arm_m": arms,
            "source": (
                f"{osim_path.name}: 2 x ({' + '.join(subs)}) max isometric force; length and "
                "moment arms force-weighted means at the upright pose (all coordinates 0), "
                "SPEC signs"
            ),
            "detail": detail,
        }
    for name, lit in LITERATURE.items():
        out[name] = {
            "fmax_n": 2.0 * lit["fmax_per_side_n"],
            "length_m": lit["length_m"],
            "moment_arm_m": [0.0, 0.0, 0.0, lit["lumbar_moment_arm_m"]],
            "source": lit["source"],
            "detail": "",
        }
    check_anatomy(out)
    return out


def check_anatomy(params: dict[str, dict]) -> None:
    """Assert every moment-arm sign that anatomy requires (fails loudly on a sign slip)."""
    joints = ("ankle", "knee", "hip", "lumbar")
    for name, rules in ANATOMY.items():
        r = params[name]["moment_arm_m"]
        for k, sign in rules:
            assert r[k] * sign > 1e-3, f"{name}: moment arm about the {joints[k]} is {r[k]:+.4f} m, anatomy needs sign {sign:+d}"
    # mono-articular muscles do not cross the other joints
    for name, k_only in (("SOL", 0), ("TA", 0), ("VAS", 1), ("BFS", 1), ("GMA", 2), ("IL", 2), ("ES", 3)):
        r = params[name]["moment_arm_m"]
        for k in range(4):
            if k != k_only:
                assert abs(r[k]) < 1e-9, f"{name} should not cross the {joints[k]}: r = {r[k]:+.4g} m"


def _fmt(x: float) -> str:
    return repr(float(round(x, 10)))


def render(params: dict[str, dict], osim_path: Path) -> str:
    lines = [
        "# Default muscle parameters for sitstand (SPEC §7). GENERATED by",
        "# scripts/derive_muscle_params.py — edit the script, not this file, then re-run it.",
        "#",
        "# Per muscle: fmax_n  = maximum isometric force of both legs (both sides for trunk muscles), N",
        "#             length_m = l^o, musculotendon length at upright standing, m",
        "#             moment_arm_m = [ankle, knee, hip, lumbar] r_ki, m; r > 0 when tension drives",
        "#               theta_k up (plantarflexion, knee flexion, hip extension, lumbar extension)",
        "#             source = where every number comes from.",
        f"# OpenSim model: {osim_path.name} (Gait 2392: Delp et al. 1990 IEEE TBME 37:757-767;",
        "#   Anderson & Pandy 1999), evaluated with OpenSim 4.6 at all coordinates = 0 (upright).",
        "",
        "[meta]",
        'generated_by = "scripts/derive_muscle_params.py"',
        f'osim_model = "{osim_path.name}"',
        'joints = ["ankle", "knee", "hip", "lumbar"]',
        'aggregation = "F^max summed over sub-muscles x 2 legs; moment arms and length force-weighted means"',
        "",
    ]
    for name in MUSCLES:
        p = params[name]
        lines.append(f"[muscles.{name}]")
        if p["detail"]:
            lines.append(f"# right side: {p['detail']}")
        lines.append(f"fmax_n = {_fmt(p['fmax_n'])}")
        lines.append(f"length_m = {_fmt(p['length_m'])}")
        lines.append(f"moment_arm_m = [{', '.join(_fmt(v) for v in p['moment_arm_m'])}]")
        src = p["source"].replace("\\", "\\\\").replace('"', '\\"')
        lines.append(f'source = "{src}"')
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--osim", type=Path, default=DEFAULT_OSIM)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--check", action="store_true", help="compare with --out instead of writing")
    args = ap.parse_args(argv)
    params = derive(args.osim)
    text = render(params, args.osim)
    for name in MUSCLES:
        p = params[name]
        print(f"{name:4s} F^max {p['fmax_n']:8.1f} N  l^o {p['length_m']:.4f} m  r "
              + " ".join(f"{v:+.4f}" for v in p["moment_arm_m"]))
    if args.check:
        same = args.out.exists() and args.out.read_text() == text
        print("up to date" if same else f"{args.out} differs from the derivation")
        return 0 if same else 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
