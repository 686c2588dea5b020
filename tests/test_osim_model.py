"""signals/osim_model.py: an .osim's markers at given coordinates — analytic joints, OpenSim 4.6
itself as the independent reference on the OpenCap session's scaled legs, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import PROJECT_ROOT
from sitstand_cli.errors import SitstandError
from sitstand_cli.signals.osim_model import read_osim

LEGS = PROJECT_ROOT / "tests" / "data" / "opencap_walk_legs_scaled.osim"


def _model(tmp_path, joint: str, markers: str = "") -> str:
    text = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="t">
<BodySet name="bodyset"><objects><Body name="link"><mass>1</mass></Body></objects></BodySet>
<JointSet name="jointset"><objects>{joint}</objects></JointSet>
<MarkerSet name="markerset"><objects>
<Marker name="tip"><socket_parent_frame>/bodyset/link</socket_parent_frame><location>0 -1 0</location></Marker>{markers}
</objects></MarkerSet></Model></OpenSimDocument>"""
    path = tmp_path / "t.osim"
    path.write_text(text, encoding="utf-8")
    return path


PIN = """<PinJoint name="pin"><socket_parent_frame>ground_offset</socket_parent_frame><socket_child_frame>link</socket_child_frame>
<coordinates><Coordinate name="q"/></coordinates>
<frames><PhysicalOffsetFrame name="ground_offset"><socket_parent>/ground</socket_parent>
<translation>0 2 0</translation><orientation>0 0 0</orientation></PhysicalOffsetFrame></frames></PinJoint>"""


def test_pin_pendulum_analytic(tmp_path):
    """A unit link hanging from (0, 2, 0), turned by q about z: its tip at (sin q, 2 − cos q, 0)."""
    m = read_osim(_model(tmp_path, PIN))
    q = np.linspace(-1.0, 2.0, 7)
    tip = m.marker_positions({"q": q}, ["tip"])["tip"]
    np.testing.assert_allclose(tip, np.column_stack([np.sin(q), 2 - np.cos(q), 0 * q]), atol=1e-12)
    assert m.rotational == {"q"} and m.coordinates == {"q"}


def test_custom_joint_rotation_then_translation_and_oriented_frames(tmp_path):
    """A CustomJoint turning by q about its frames' x, which the offset frames' orientation
    (0, 0, 90°) makes ground's y, then sliding 0.5·q along the parent frame's x (ground's y).
    Both offset frames carry the same orientation, so at q = 0 the link's axes are ground's and
    its tip is at (0, −1, 0); a turn about y keeps the tip on the y axis, and the slide moves it
    up by 0.5·q: (0, −1 + 0.5 q, 0); a marker at the link's (1, 0, 0) circles about y:
    (cos q, 0.5 q, −sin q)."""
    joint = """<CustomJoint name="c"><socket_parent_frame>g_off</socket_parent_frame><socket_child_frame>l_off</socket_child_frame>
<coordinates><Coordinate name="q"/></coordinates>
<frames><PhysicalOffsetFrame name="g_off"><socket_parent>/ground</socket_parent><translation>0 0 0</translation>
<orientation>0 0 1.5707963267948966</orientation></PhysicalOffsetFrame>
<PhysicalOffsetFrame name="l_off"><socket_parent>/bodyset/link</socket_parent><translation>0 0 0</translation>
<orientation>0 0 1.5707963267948966</orientation></PhysicalOffsetFrame></frames>
<SpatialTransform>
<TransformAxis name="rotation1"><coordinates>q</coordinates><axis>1 0 0</axis><LinearFunction name="function"><coefficients>1 0</coefficients></LinearFunction></TransformAxis>
<TransformAxis name="rotation2"><coordinates></coordinates><axis>0 1 0</axis><Constant name="function"><value>0</value></Constant></TransformAxis>
<TransformAxis name="rotation3"><coordinates></coordinates><axis>0 0 1</axis><Constant name="function"><value>0</value></Constant></TransformAxis>
<TransformAxis name="translation1"><coordinates>q</coordinates><axis>1 0 0</axis><MultiplierFunction name="function"><function>
<PolynomialFunction name="function"><coefficients>1 0</coefficients></PolynomialFunction></function><scale>0.5</scale></MultiplierFunction></TransformAxis>
</SpatialTransform></CustomJoint>"""
    side = '<Marker name="side"><socket_parent_frame>/bodyset/link</socket_parent_frame><location>1 0 0</location></Marker>'
    m = read_osim(_model(tmp_path, joint, side))
    q = np.array([0.0, 0.3, -0.7, 1.2])
    pos = m.marker_positions({"q": q}, ["tip", "side"])
    np.testing.assert_allclose(pos["tip"], np.column_stack([0 * q, -1 + 0.5 * q, 0 * q]), atol=1e-12)
    np.testing.assert_allclose(pos["side"], np.column_stack([np.cos(q), 0.5 * q, -np.sin(q)]), atol=1e-12)
    assert m.coordinates == {"q"} and m.rotational == {"q"}


def test_against_opensim_on_the_scaled_legs():
    """The OpenCap session's scaled legs (walker knee: an oblique axis, polynomial coupled
    rotations and translations, per-side scale factors) at random poses: the same marker
    positions as OpenSim 4.6 computes, to 1e-12 m."""
    osim = pytest.importorskip("opensim")
    osim.Logger.removeFileSink()   # no opensim.log beside the test's files
    ours = read_osim(LEGS)
    model = osim.Model(str(LEGS))
    state = model.initSystem()
    cs, ms = model.getCoordinateSet(), model.getMarkerSet()
    rng = np.random.default_rng(7)
    coords = {cs.get(i).getName(): rng.uniform(-0.6, 1.4, 6) for i in range(cs.getSize())}
    assert set(coords) == ours.coordinates
    assert ours.rotational == set(coords) - {"pelvis_tx", "pelvis_ty", "pelvis_tz"}
    names = [ms.get(i).getName() for i in range(ms.getSize())]
    pos = ours.marker_positions(coords, names)
    for k in range(6):
        for name, values in coords.items():
            cs.get(name).setValue(state, float(values[k]), False)
        model.realizePosition(state)
        for name in names:
            p = ms.get(name).getLocationInGround(state)
            np.testing.assert_allclose(pos[name][k], [p.get(0), p.get(1), p.get(2)], atol=1e-12, err_msg=name)


def test_refusals_name_what_is_wrong(tmp_path):
    ball = PIN.replace("<PinJoint", "<BallJoint").replace("</PinJoint>", "</BallJoint>")
    m = read_osim(_model(tmp_path, ball))
    with pytest.raises(SitstandError, match=r"joint pin \(BallJoint\) is not supported"):
        m.marker_positions({"q": np.zeros(2)}, ["tip"])
    m = read_osim(_model(tmp_path, PIN))
    with pytest.raises(SitstandError, match="no marker knee in the model's MarkerSet"):
        m.marker_positions({"q": np.zeros(2)}, ["knee"])
    with pytest.raises(SitstandError, match="coordinate q is needed by the model and missing from the IK"):
        m.marker_positions({"other": np.zeros(2)}, ["tip"])
    bad = PIN.replace("<coordinates><Coordinate", "<SpatialTransform><TransformAxis name='rotation1'><coordinates>q</coordinates>"
                      "<axis>0 0 1</axis><StepFunction name='function'/></TransformAxis></SpatialTransform><coordinates><Coordinate")
    bad = bad.replace("<PinJoint", "<CustomJoint").replace("</PinJoint>", "</CustomJoint>")
    m = read_osim(_model(tmp_path, bad))   # read: refused only where a marker's pose needs it
    with pytest.raises(SitstandError, match="joint pin rotation1: transform function StepFunction is not supported"):
        m.marker_positions({"q": np.zeros(2)}, ["tip"])
    (tmp_path / "x.osim").write_text("<notosim", encoding="utf-8")
    with pytest.raises(SitstandError, match="not a readable OpenSim model"):
        read_osim(tmp_path / "x.osim")


def test_model_knee_theta_on_a_two_link_leg(tmp_path):
    """signals/reference.model_knee_theta: a thigh hanging from a hip pin and a shank from a knee
    pin (both about OpenSim's z, the lab's right), hip, knee and ankle markers on the links' lines
    (the knee marker 5 cm lateral, which the sagittal projection ignores): θ2 = −knee (a turn
    about +z swings the shank forward, extension in SPEC's sign), whatever the hip angle; the
    IK's degrees are converted, and a side the model lacks is left out."""
    from sitstand_cli.signals.reference import model_knee_theta

    pin = ("<PinJoint name='{n}'><socket_parent_frame>{pf}</socket_parent_frame><socket_child_frame>{c}</socket_child_frame>"
           "<coordinates><Coordinate name='{n}'/></coordinates><frames><PhysicalOffsetFrame name='{pf}'>"
           "<socket_parent>{pb}</socket_parent><translation>{t}</translation><orientation>0 0 0</orientation>"
           "</PhysicalOffsetFrame></frames></PinJoint>")
    joints = (pin.format(n="hip", pf="g_off", c="thigh", pb="/ground", t="0 1 0")
              + pin.format(n="knee", pf="t_off", c="shank", pb="/bodyset/thigh", t="0 -0.5 0"))
    marker = "<Marker name='{n}'><socket_parent_frame>/bodyset/{b}</socket_parent_frame><location>{x}</location></Marker>"
    markers = (marker.format(n="RHJC", b="thigh", x="0 0 0") + marker.format(n="r_knee", b="thigh", x="0 -0.5 0.05")
               + marker.format(n="r_ankle", b="shank", x="0 -0.5 0"))
    path = tmp_path / "leg.osim"
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8" ?><OpenSimDocument Version="40000"><Model name="leg">
<BodySet name="bodyset"><objects><Body name="thigh"/><Body name="shank"/></objects></BodySet>
<JointSet name="jointset"><objects>{joints}</objects></JointSet>
<MarkerSet name="markerset"><objects>{markers}</objects></MarkerSet></Model></OpenSimDocument>""", encoding="utf-8")
    model = read_osim(path)
    knee_deg = np.array([0.0, -10.0, -45.0, -90.0, 5.0])
    hip_deg = np.array([0.0, 30.0, -20.0, 80.0, 10.0])
    lmap = {"trochanter": ["RHJC", "LHJC"], "knee": ["r_knee", "L_knee"], "ankle": ["r_ankle", "L_ankle"]}
    th = model_knee_theta(model, {"hip": hip_deg, "knee": knee_deg}, {"hip": "deg", "knee": "deg"}, lmap,
                          np.array([1.0, 0.0, 0.0]))
    assert set(th) == {"R", "both"}
    np.testing.assert_allclose(np.degrees(th["R"]), -knee_deg, atol=1e-9)
    np.testing.assert_allclose(th["both"], th["R"])
    with pytest.raises(SitstandError, match="has none of the hip, knee and ankle markers"):
        model_knee_theta(model, {"hip": hip_deg, "knee": knee_deg}, {}, {"knee": ["LKNE"]}, np.array([1.0, 0.0, 0.0]))


@pytest.mark.parametrize("n", [2, 3, 4, 13])
def test_simm_spline_equals_opensim(n):
    """SimmSpline (gait2392's knee translations, the patella): the values OpenSim 4.6 computes,
    inside the knots and extended linearly outside, for 2, 3 (one parabola), 4 and 13 knots."""
    osim = pytest.importorskip("opensim")
    from sitstand_cli.signals.osim_model import _simm_spline

    rng = np.random.default_rng(n)
    x = np.sort(rng.uniform(-1.0, 2.0, n))
    y = rng.normal(0.0, 0.05, n)
    ref = osim.SimmSpline()
    for xi, yi in zip(x, y):
        ref.addPoint(float(xi), float(yi))
    q = np.linspace(x[0] - 0.3, x[-1] + 0.3, 41)
    expected = [ref.calcValue(osim.Vector(1, float(v))) for v in q]
    np.testing.assert_allclose(_simm_spline(x, y, "t")(q), expected, rtol=1e-10, atol=1e-12)


def test_simm_spline_of_three_knots_is_their_parabola():
    """Three knots: FMM's end conditions make the spline the parabola through them
    (y = −0.61333 x² + 1.61333 x through (0, 0), (1, 1), (2.5, 0.2)), linear outside."""
    from sitstand_cli.signals.osim_model import _simm_spline

    a, b = -2.3 / 3.75, 1 + 2.3 / 3.75
    f = _simm_spline(np.array([0.0, 1.0, 2.5]), np.array([0.0, 1.0, 0.2]), "t")
    q = np.array([0.0, 0.5, 1.0, 1.7, 2.5])
    np.testing.assert_allclose(f(q), a * q ** 2 + b * q, atol=1e-12)
    np.testing.assert_allclose(f(np.array([-1.0, 3.5])), [-b, 0.2 + (2 * a * 2.5 + b)], atol=1e-12)


def test_full_gait2392_model_against_opensim():
    """A whole model file (gait2392: 12 CustomJoints, SimmSpline knee translations, muscles and
    wrap objects, which are skipped): points fixed on the femur, tibia, calcaneus and torso at
    random poses, as OpenSim 4.6 puts them (the model has no markers: they are added here)."""
    import dataclasses

    from conftest import shared_file

    osim = pytest.importorskip("opensim")
    osim.Logger.removeFileSink()
    path = shared_file("models/gait2392_thelen2003muscle.osim")
    points = {"p_femur": ("femur_r", [0.01, -0.3, 0.05]), "p_tibia": ("tibia_l", [-0.02, -0.35, -0.04]),
              "p_calcn": ("calcn_r", [0.15, 0.02, 0.0]), "p_torso": ("torso", [0.05, 0.4, 0.1])}
    ours = read_osim(path)
    ours = dataclasses.replace(ours, markers={k: (b, np.array(x)) for k, (b, x) in points.items()})
    model = osim.Model(str(path))
    state = model.initSystem()
    cs = model.getCoordinateSet()
    rng = np.random.default_rng(3)
    names = [cs.get(i).getName() for i in range(cs.getSize())]
    coords = {n: rng.uniform(-0.5, 0.9, 4) for n in names}
    pos = ours.marker_positions(coords, list(points))
    for k in range(4):
        for n in names:
            cs.get(n).setValue(state, float(coords[n][k]), False)
        model.realizePosition(state)
        for name, (body, x) in points.items():
            p = model.getBodySet().get(body).findStationLocationInGround(state, osim.Vec3(*x))
            np.testing.assert_allclose(pos[name][k], [p.get(0), p.get(1), p.get(2)], atol=1e-10, err_msg=name)
