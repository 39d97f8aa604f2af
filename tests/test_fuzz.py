"""The input contract, fuzzed: generated documents and options through the CLI, in process.

For every input parser (target specs, CAMERA.json, RIG.json, POSE.json, the locate CSV, the
numeric options) hypothesis generates documents mixing valid values with extreme, missing,
wrong-typed, NaN and huge ones. Each run must end in a valid result or exactly one
``circlecal: error:`` line with exit 1 or 2: no traceback, no warning text, no file written
on failure, and the inputs unchanged.

``make test`` runs a few hundred examples per parser; ``make fuzz`` runs 10,000
(``HYPOTHESIS_PROFILE=fuzz``).
"""

import contextlib
import hashlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from circlecal.cli import main

settings.register_profile("default", max_examples=150, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", max_examples=10_000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

pytestmark = pytest.mark.slow

SMALL_CAMERA = {"schema": "circlecal.camera/1", "width": 64, "height": 48, "model": "brown5",
                "K": [[80, 0, 31.5], [0, 80, 23.5], [0, 0, 1]], "dist": [-0.1, 0, 0, 0, 0]}
RIG = {"schema": "circlecal.rig/1", "left": SMALL_CAMERA, "right": SMALL_CAMERA,
       "R": np.eye(3).tolist(), "T": [-60.0, 0.0, 0.0]}

# numbers a user (or a broken tool) might write: ordinary, extreme, non-finite, wrong-typed
numbers = st.one_of(
    st.integers(min_value=-10**30, max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 1e-300, 1e308, -1e308, 0.5, 12, 100, 640, 480, 1e6]),
)
junk = st.one_of(st.none(), st.booleans(), st.text(max_size=8), st.lists(numbers, max_size=4),
                 st.dictionaries(st.text(max_size=4), numbers, max_size=2))
value = st.one_of(numbers, junk)


def _digest(paths) -> dict:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "camera.json").write_text(json.dumps(SMALL_CAMERA))
    (d / "rig.json").write_text(json.dumps(RIG))
    (d / "pose.json").write_text(json.dumps({"distance": 800, "tilt": 20}))
    import cv2

    cv2.imwrite(str(d / "blank.png"), np.full((48, 64), 200, np.uint8))
    return d


def contract(args, inputs, outputs) -> int:
    """Run the CLI in process and check the contract; returns the exit code."""
    for p in outputs:
        Path(p).unlink(missing_ok=True)
    before = _digest(inputs)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in args])
    text = err.getvalue()
    assert rc in (0, 1, 2), (rc, text)
    assert "Traceback" not in text and "Warning:" not in text, text
    assert "internal error" not in text, text
    if rc != 0:
        lines = text.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("circlecal: error: "), text
        for p in outputs:
            assert not Path(p).exists(), f"{p} written on failure"
    assert _digest(inputs) == before, "an input changed"
    assert not list(Path(outputs[0]).parent.glob(".*.tmp")) if outputs else True
    return rc


def _write(path: Path, doc) -> Path:
    try:
        text = json.dumps(doc, allow_nan=True)
    except (TypeError, ValueError, OverflowError):
        text = repr(doc)
    path.write_text(text)
    return path


circle = st.fixed_dictionaries({"id": st.one_of(st.text(max_size=3), st.integers(), junk),
                                "x": value, "y": value, "r": value})
grid = st.dictionaries(st.sampled_from(["rows", "cols", "spacing", "radius", "layout", "pitch"]),
                       st.one_of(value, st.sampled_from(["symmetric", "asymmetric",
                                                         "hexagonal"]),
                                 st.integers(1, 12)), max_size=6)
target_spec = st.one_of(
    st.fixed_dictionaries({"circles": st.lists(circle, max_size=6)},
                          optional={"name": value, "dark_on_light": value}),
    st.fixed_dictionaries({"grid": grid}, optional={"name": value, "circles": junk}),
    value)


@given(spec=target_spec, yaml_file=st.booleans())
def test_target_specs(workdir, spec, yaml_file):
    import yaml

    path = workdir / ("spec.yaml" if yaml_file else "spec.json")
    if yaml_file:
        try:
            path.write_text(yaml.safe_dump(spec))
        except yaml.YAMLError:
            path.write_text(str(spec))
    else:
        _write(path, spec)
    contract(["target", path, "-o", workdir / "t.svg"], [path], [workdir / "t.svg"])


camera_doc = st.fixed_dictionaries(
    {}, optional={"schema": st.sampled_from(["circlecal.camera/1", "circlecal.rig/1", "x"]),
                  "width": st.one_of(st.just(64), value), "height": st.one_of(st.just(48), value),
                  "model": st.one_of(st.sampled_from(["pinhole", "radial2", "brown5",
                                                      "rational8"]), value),
                  "K": st.one_of(st.just(SMALL_CAMERA["K"]),
                                 st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=3,
                                          max_size=3), value),
                  "dist": st.one_of(st.lists(numbers, max_size=9), value)})


@given(doc=camera_doc)
def test_camera_files(workdir, doc):
    path = _write(workdir / "cam_fuzz.json", doc)
    contract(["detect", workdir / "blank.png", "--target", "cumcm2008", "--camera", path],
             [path, workdir / "blank.png"], [])


rig_doc = st.fixed_dictionaries(
    {"schema": st.sampled_from(["circlecal.rig/1", "circlecal.camera/1"])},
    optional={"left": st.one_of(st.just(SMALL_CAMERA), camera_doc),
              "right": st.one_of(st.just(SMALL_CAMERA), camera_doc),
              "R": st.one_of(st.just(np.eye(3).tolist()),
                             st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=3,
                                      max_size=3), value),
              "T": st.one_of(st.just([-60.0, 0, 0]), st.lists(numbers, min_size=3, max_size=3),
                             value)})
pixel = st.tuples(numbers, numbers).map(lambda p: ",".join(map(str, p)))


@given(doc=rig_doc, left=pixel, right=pixel)
def test_rig_files_and_pixels(workdir, doc, left, right):
    path = _write(workdir / "rig_fuzz.json", doc)
    contract(["locate", path, "--left", left, "--right", right], [path], [])


def _rig2(cameras, extrinsics, extra):
    return {"schema": "circlecal.rig/2", "cameras": cameras, "extrinsics": extrinsics, **extra}


# camera names: safe ones, and what a user or a broken tool might write instead (paths,
# dots, quotes, newlines, positions, a case twin, the board poses' reserved names)
camera_name = st.one_of(
    st.sampled_from(["a", "b", "c", "A", "cam.0", "../escape", "/abs", "a b", 'q"', "x\ny",
                     "0", "1", "12", "view0", "viewer", "_u", "-d", "x" * 33, ""]),
    st.text(max_size=6), value)
named_camera = st.one_of(st.just(dict(SMALL_CAMERA, name="a")),
                         st.just(dict(SMALL_CAMERA, name="b")),
                         camera_doc.map(lambda d: dict(d, name="c")),
                         camera_name.map(lambda n: dict(SMALL_CAMERA, name=n)), value)
extrinsic = st.one_of(
    st.just({"name": "a", "R": np.eye(3).tolist(), "T": [0.0, 0, 0]}),
    st.fixed_dictionaries({}, optional={
        "name": st.one_of(st.sampled_from(["a", "b", "c"]), camera_name),
        "R": st.one_of(st.just(np.eye(3).tolist()),
                       st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=3,
                                max_size=3), value),
        "T": st.one_of(st.just([-60.0, 0, 0]), st.lists(numbers, min_size=3, max_size=3),
                       value)}), value)
# the rig/2 structure beside the cameras: the graph's links and tree, and covariance
# parameter names (of cameras, of board poses, dotted, unknown) with matrices of any shape
graph_name = st.one_of(st.sampled_from(["a", "b", "c", "d"]), camera_name)
graph = st.fixed_dictionaries({}, optional={
    "links": st.one_of(st.lists(st.fixed_dictionaries(
        {"cameras": st.one_of(st.lists(graph_name, max_size=3), value),
         "shared": st.one_of(st.integers(-2, 30), value)}), max_size=3), value),
    "tree": st.one_of(st.dictionaries(graph_name.filter(lambda v: isinstance(v, str)),
                                      graph_name, max_size=3), value)})
parameter_name = st.one_of(
    st.sampled_from(["a.fx", "b.fx", "b.rx", "b.tz", "c.k1", "a.rx", "view0.rx", "cam.0.fx",
                     "b.shoe", "rig.rx", "b.fx"]),
    st.tuples(camera_name, st.sampled_from(["fx", "rx", "k2"])).map(
        lambda t: f"{t[0]}.{t[1]}"), value)
covariance = st.one_of(
    st.fixed_dictionaries({"parameters": st.just(["b.rx"]), "matrix": st.just([[1e-6]])}),
    st.lists(parameter_name, max_size=3).flatmap(lambda names: st.fixed_dictionaries(
        {"parameters": st.just(names),
         "matrix": st.one_of(st.just(np.eye(len(names)).tolist()),
                             st.just((-np.eye(len(names))).tolist()),
                             st.lists(st.lists(numbers, min_size=len(names),
                                               max_size=len(names)),
                                      min_size=len(names), max_size=len(names)), value)})),
    value)
rig2_doc = st.builds(_rig2, st.one_of(st.lists(named_camera, max_size=4), value),
                     st.one_of(st.lists(extrinsic, max_size=4), value),
                     st.fixed_dictionaries({}, optional={
                         "covariance": covariance, "graph": st.one_of(graph, value),
                         "reference": st.one_of(graph_name, value)}))
view_option = st.tuples(st.one_of(st.sampled_from(["a", "b", "c", "1", "2", "9", "", "x",
                                                   "0", "-1", "1" * 30, "a.b", "A"]),
                                  st.text(max_size=4)), pixel).map(
    lambda p: f"{p[0]}={p[1]}")


@given(doc=rig2_doc, views=st.lists(view_option, min_size=1, max_size=3))
def test_rig2_files_and_views(workdir, doc, views):
    path = _write(workdir / "rig2_fuzz.json", doc)
    contract(["locate", path, *[a for v in views for a in ("--view", v)]], [path], [])


@pytest.fixture(scope="module")
def rig2_file(workdir):
    """A rig/2 document as `circlecal rig` writes it (:func:`helpers.exact_line_rig`)."""
    from helpers import exact_line_rig

    return exact_line_rig().to_document()


# changes to a sound rig/2 document: a camera renamed, dropped or left in the graph alone, a
# link or tree entry pointed elsewhere, a covariance parameter or an observation's camera
# renamed, the reference changed
rig2_change = st.tuples(
    st.sampled_from(["rename", "drop", "drop_camera_only", "link", "tree", "parameter",
                     "observation", "reference"]),
    st.integers(0, 40), st.one_of(st.sampled_from(["cam0", "cam1", "cam2"]), graph_name))


def _changed(doc, changes):
    doc = json.loads(json.dumps(doc))
    for kind, k, v in changes:
        cams, ext, g = doc["cameras"], doc["extrinsics"], doc["graph"]
        if kind == "rename" and cams:
            cams[k % len(cams)]["name"] = v
        elif kind == "drop" and cams and ext:
            cams.pop(k % len(cams))
            ext.pop(k % len(ext))
        elif kind == "drop_camera_only" and cams:
            cams.pop(k % len(cams))
        elif kind == "link" and g["links"]:
            g["links"][k % len(g["links"])]["cameras"][k % 2] = v
        elif kind == "tree" and g["tree"]:
            key = sorted(g["tree"])[k % len(g["tree"])]
            g["tree"][key] = v
        elif kind == "parameter":
            names = doc["covariance"]["parameters"]
            p = names[k % len(names)].rpartition(".")[2]
            names[k % len(names)] = f"{v}.{p}"
        elif kind == "observation" and doc["observations"]:
            doc["observations"][k % len(doc["observations"])]["camera"] = v
        elif kind == "reference":
            doc["reference"] = v
    return doc


@settings(max_examples=int(os.environ.get("FUZZ_REPORT_EXAMPLES", "40")))
@given(changes=st.lists(rig2_change, min_size=1, max_size=3),
       views=st.lists(view_option, min_size=2, max_size=3))
def test_rig2_structure_through_locate_and_report(workdir, rig2_file, changes, views):
    """A sound rig/2 document with its names, graph, covariance names and observations
    changed: `locate --view` and `report` give a result or one error line, never a crash;
    a document whose graph, observations or covariance name a camera it lacks is refused
    by both."""
    doc = _changed(rig2_file, changes)
    path = _write(workdir / "rig2_changed.json", doc)
    out = workdir / "rig2_report.html"
    rc_report = contract(["report", path, "-o", out], [path], [out])
    rc_locate = contract(["locate", path, *[a for v in views for a in ("--view", v)]],
                         [path], [])
    names = [c.get("name") for c in doc["cameras"]]
    named = [n for lk in doc["graph"]["links"] for n in lk["cameras"]] + \
        list(doc["graph"]["tree"]) + list(doc["graph"]["tree"].values()) + \
        [o["camera"] for o in doc["observations"]]
    if any(n not in names for n in named) or len(doc["cameras"]) != len(doc["extrinsics"]):
        assert rc_report != 0 and rc_locate != 0, (names, named)


names_option = st.one_of(
    st.lists(camera_name.filter(lambda v: isinstance(v, str)), min_size=0, max_size=3).map(
        ",".join), st.text(max_size=12))
camera_file_key = st.one_of(st.sampled_from(["1", "2", "3", "0", "cam0", "cam1", "b", "",
                                             "1" * 30, "-1", "a.b"]), st.text(max_size=4))


@given(names=st.one_of(st.none(), names_option),
       keys=st.lists(camera_file_key, max_size=3), mrcal=st.booleans())
def test_rig_names_and_camera_files(workdir, names, keys, mrcal):
    """`rig --names` and `--camera-file KEY=` through the contract, on camera folders with no
    images: every run ends in one error line (names and keys first, then the empty folders),
    and nothing is written anywhere, not even by a name that is a path."""
    for n in ("cam0", "cam1"):
        (workdir / "empty" / n).mkdir(parents=True, exist_ok=True)
    (workdir / "models").mkdir(exist_ok=True)
    out = workdir / "rig_out.json"
    args = ["rig", "--camera", workdir / "empty" / "cam0", "--camera",
            workdir / "empty" / "cam1", "--target", "cumcm2008", "--quiet", "--jobs", "1"]
    args += ["-o", workdir / "models", "--format", "mrcal"] if mrcal else ["-o", out]
    if names is not None:
        args.append(f"--names={names}")
    for k in keys:
        args.append(f"--camera-file={k}={workdir / 'camera.json'}")
    before = sorted(p.name for p in workdir.parent.iterdir())
    rc = contract(args, [workdir / "camera.json"], [out])
    assert rc != 0  # no images: never a rig
    assert sorted(p.name for p in workdir.parent.iterdir()) == before
    assert not list((workdir / "models").iterdir())


pose_doc = st.one_of(
    st.fixed_dictionaries({}, optional={"distance": value, "tilt": value, "tilt_axis": value,
                                        "roll": value, "look_at": st.one_of(
                                            st.lists(numbers, max_size=3), value)}),
    st.fixed_dictionaries({}, optional={"R": st.one_of(st.just(np.eye(3).tolist()), value),
                                        "t": st.one_of(st.lists(numbers, min_size=3,
                                                                max_size=3), value)}),
    value)


@given(doc=pose_doc)
def test_pose_files(workdir, doc):
    path = _write(workdir / "pose_fuzz.json", doc)
    out = workdir / "p.png"
    contract(["render", "--target", "cumcm2008", "--camera", workdir / "camera.json",
              "--pose", path, "-o", out, "--supersample", "1"], [path], [out])


csv_line = st.one_of(
    st.lists(numbers, min_size=1, max_size=5).map(lambda v: ",".join(map(str, v))),
    st.text(max_size=20), st.just("xl,yl,xr,yr"), st.just("# comment"),
    st.tuples(st.floats(0, 63), st.floats(0, 47), st.floats(0, 63), st.floats(0, 47))
    .map(lambda v: ",".join(f"{x:.3f}" for x in v)))


@given(lines=st.lists(csv_line, max_size=6), bom=st.booleans())
def test_locate_csv(workdir, lines, bom):
    path = workdir / "pairs.csv"
    path.write_bytes(("\ufeff" if bom else "").encode() + "\n".join(lines).encode("utf-8",
                                                                                "surrogatepass"))
    contract(["locate", workdir / "rig.json", "--csv", path], [path], [])


option_value = st.one_of(numbers.map(str), st.text(max_size=6),
                         st.tuples(numbers, numbers).map(lambda p: f"{p[0]},{p[1]}"))
render_options = st.dictionaries(
    st.sampled_from(["--blur", "--noise", "--electrons", "--vignetting", "--gamma", "--paper",
                     "--ink", "--seed", "--jpeg", "--supersample", "--motion-blur",
                     "--gradient", "--board-margin", "--frame", "--rim", "--surround",
                     "--bits"]), option_value, max_size=4)


@given(opts=render_options)
def test_render_options(workdir, opts):
    out = workdir / "o.png"
    args = ["render", "--target", "cumcm2008", "--camera", workdir / "camera.json", "--pose",
            workdir / "pose.json", "-o", out]
    for k, v in opts.items():
        args += [f"{k}={v}"]
    if "--supersample" not in opts:
        args += ["--supersample", "1"]
    contract(args, [workdir / "camera.json", workdir / "pose.json"], [out])


calibrate_options = st.dictionaries(
    st.sampled_from(["--focal", "--principal-point", "--f-scale", "--outlier-sigma",
                     "--holdout", "--fix", "--model", "--loss", "--jobs"]),
    st.one_of(option_value, st.sampled_from(["k3", "p1,p2", "fx", "k7", "radial2", "cauchy"])),
    max_size=4)


@given(opts=calibrate_options)
def test_calibrate_options(workdir, opts):
    out = workdir / "c.json"
    args = ["calibrate", workdir / "blank.png", "--target", "cumcm2008", "-o", out, "--quiet",
            "--jobs=1"]
    for k, v in opts.items():
        args += [f"{k}={v}"]
    rc = contract(args, [workdir / "blank.png"], [out])
    assert rc != 0  # a blank image never calibrates
    assert math.isfinite(1.0)


view_csv_line = st.one_of(
    st.lists(st.one_of(numbers.map(str), st.just(""), st.just("nan")), min_size=1,
             max_size=8).map(",".join),
    st.text(max_size=20), st.just("x_cam0,y_cam0,x_cam1,y_cam1,x_cam2,y_cam2"),
    st.just("# comment"),
    st.lists(st.one_of(st.floats(0, 1279).map(lambda x: f"{x:.3f}"), st.just("")),
             min_size=6, max_size=6).map(",".join))


@given(lines=st.lists(view_csv_line, max_size=5), bom=st.booleans(),
       allow=st.booleans())
def test_locate_csv_for_n_views(workdir, rig2_file, lines, bom, allow):
    """The N-view CSV of a rig/2 file (x,y per camera, empty where a camera did not see the
    point): a table of points or one error line, never a crash."""
    rig = _write(workdir / "rig2_csv.json", rig2_file)
    path = workdir / "views.csv"
    path.write_bytes(("\ufeff" if bom else "").encode() + "\n".join(lines).encode(
        "utf-8", "surrogatepass"))
    contract(["locate", rig, "--csv", path, *(["--allow-inconsistent"] if allow else [])],
             [path, rig], [])
