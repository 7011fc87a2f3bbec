"""Fuzzed bad input (hypothesis): demonstration files, task files, skill-library files.

Every malformed input must raise the loader's own error (DemonstrationError, TaskError,
LibraryError: ValueError subclasses naming the file and field), never an exception from
deep inside numpy, yaml or zipfile; and a failed load or save never changes a byte of the
other skills' files. Deterministic (``derandomize=True``) and small (``max_examples``
modest) so that the whole file runs in a few seconds.

Loader bugs these tests found and that were fixed in the loaders: an unhashable unit
(``units: {"time": ["s"]}``) raised TypeError; a non-UTF-8 CSV raised UnicodeDecodeError;
a text, bool or complex NPZ array raised ValueError or was silently cast; a path too long
for the file system raised OSError (demonstrations and tasks); ``physics_step: 1e-300`` or
a phase of 1e308 s was accepted (the run would allocate a log of that many ticks); a skill
record that is a JSON list, an ``arrays`` field that is a number or a path out of the
library folder, ``parameters`` that are a list, an invalid DMP parameter or misshaped DMP
arrays raised AttributeError/TypeError/ValueError/IndexError or read outside the library.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qpdual.sim.tasks import TaskError, load_task, loads_task, parse_task
from qpdual.skills.bundled import ensure_library
from qpdual.skills.demonstrations import DemonstrationError, load_demonstration
from qpdual.skills.library import LibraryError, SkillLibrary
from qpdual.skills.make_bundled_demos import bundled_demonstration
from qpdual.resources import tasks_dir

FUZZ = settings(max_examples=40, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# JSON-able junk of every type, including the awkward ones
scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
junk = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                     st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                    max_leaves=12)


def assert_clean_error(error_type, call) -> Exception:
    """``call()`` raises ``error_type`` (a ValueError subclass) with a message."""
    with pytest.raises(error_type) as info:
        call()
    assert isinstance(info.value, ValueError) and str(info.value)
    return info.value


# ---------------------------------------------------------------------------- demonstrations
GOOD_CSV = bundled_demonstration("pick_and_place.csv").read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


def load_or_error(path: Path):
    """Loads, or raises DemonstrationError; anything else fails the test."""
    try:
        demo = load_demonstration(path)
    except DemonstrationError as exc:
        assert str(path) in str(exc) or str(exc).startswith(str(path)[:20])
        return None
    assert np.all(np.isfinite(demo.t)) and np.all(np.diff(demo.t) > 0)
    assert np.all(np.isfinite(demo.position))
    return demo


@FUZZ
@given(cut=st.integers(min_value=0, max_value=len(GOOD_CSV)))
def test_a_truncated_csv_demonstration_loads_cleanly_or_raises_demonstration_error(demo_dir, cut):
    path = demo_dir / "truncated.csv"
    path.write_text(GOOD_CSV[:cut], encoding="utf-8")
    load_or_error(path)


@FUZZ
@given(data=st.binary(max_size=400), prefix=st.sampled_from(["", "# format: \"qpdual-demonstration\"\n", "t,x,y\n"]))
def test_random_bytes_in_a_csv_demonstration_raise_demonstration_error(demo_dir, data, prefix):
    path = demo_dir / "bytes.csv"
    path.write_bytes(prefix.encode() + data)
    load_or_error(path)


@FUZZ
@given(key=st.sampled_from(["version", "format", "units", "obstacles"]), value=junk)
def test_junk_metadata_in_a_csv_demonstration_raises_demonstration_error(demo_dir, key, value):
    lines = [line for line in GOOD_CSV.splitlines() if not line.startswith(f"# {key}:")]
    lines.insert(1, f"# {key}: {json.dumps(value)}")
    path = demo_dir / "metadata.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    load_or_error(path)


def test_a_wrong_version_is_named_in_the_error(demo_dir):
    path = demo_dir / "v2.csv"
    path.write_text(GOOD_CSV.replace("# version: 1", "# version: 2"), encoding="utf-8")
    error = assert_clean_error(DemonstrationError, lambda: load_demonstration(path))
    assert error.field == "version" and "2" in str(error)


def _npz_bytes(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


GOOD_NPZ = _npz_bytes(t=np.linspace(0.0, 2.0, 50), position=np.random.default_rng(0).normal(size=(50, 3)) * 0.01
                      + np.linspace(0, 0.1, 50)[:, None],
                      metadata=np.array(json.dumps({"format": "qpdual-demonstration", "version": 1})))


@FUZZ
@given(positions=st.lists(st.integers(min_value=0, max_value=len(GOOD_NPZ) - 1), min_size=1, max_size=8),
       values=st.lists(st.integers(min_value=0, max_value=255), min_size=8, max_size=8),
       cut=st.one_of(st.none(), st.integers(min_value=0, max_value=len(GOOD_NPZ))))
def test_corrupted_npz_bytes_raise_demonstration_error(demo_dir, positions, values, cut):
    data = bytearray(GOOD_NPZ)
    for i, v in zip(positions, values):
        data[i] = v
    path = demo_dir / "corrupt.npz"
    path.write_bytes(bytes(data[:cut]) if cut is not None else bytes(data))
    load_or_error(path)


array_dtypes = st.sampled_from(["f8", "f4", "i4", "u1", "?", "c16", "U3", "S3", "M8[s]"])


@FUZZ
@given(field=st.sampled_from(["t", "position", "orientation", "force", "metadata"]), dtype=array_dtypes,
       shape=st.lists(st.integers(min_value=0, max_value=5), max_size=3))
def test_npz_arrays_of_wrong_types_and_shapes_raise_demonstration_error(demo_dir, field, dtype, shape):
    arrays = {"t": np.linspace(0.0, 1.0, 5), "position": np.zeros((5, 3))}
    arrays[field] = np.zeros(shape, dtype=dtype)
    path = demo_dir / "typed.npz"
    path.write_bytes(_npz_bytes(**arrays))
    load_or_error(path)


def test_a_pickled_object_array_in_an_npz_is_refused_not_unpickled(demo_dir):
    path = demo_dir / "pickled.npz"
    path.write_bytes(_npz_bytes(t=np.array([0.0, 1.0]), position=np.array([{"a": 1}, {"b": 2}], dtype=object)))
    error = assert_clean_error(DemonstrationError, lambda: load_demonstration(path))
    assert "pickle" in str(error)


@FUZZ
@given(name=st.one_of(st.text(min_size=1, max_size=30), st.just("x" * 5000 + ".csv"), st.just("a\x00b.npz"),
                      st.just("../../../../etc/passwd.csv"), st.just(".")))
def test_odd_paths_raise_demonstration_error(demo_dir, name):
    load_or_error(demo_dir / name) if "\x00" not in name else assert_clean_error(
        DemonstrationError, lambda: load_demonstration(str(demo_dir) + "/" + name))


def test_a_huge_csv_row_count_with_one_bad_cell_names_the_row(demo_dir):
    rows = "\n".join(f"{i * 0.001},{i * 1e-4},0.0,0.0" for i in range(200_000))
    path = demo_dir / "huge.csv"
    path.write_text("t,x,y,z\n" + rows + "\n199.9999,oops,0,0\n", encoding="utf-8")
    error = assert_clean_error(DemonstrationError, lambda: load_demonstration(path))
    assert "row 200001" in str(error) and "'oops'" in str(error)


# ---------------------------------------------------------------------------- task files
GOOD_TASK = yaml.safe_load((tasks_dir() / "pick_and_place_obstacle.yaml").read_text(encoding="utf-8"))


def _paths(doc, prefix=()):
    """Every key path of a nested task document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


TASK_PATHS = list(_paths(GOOD_TASK))


@FUZZ
@given(where=st.sampled_from(TASK_PATHS), value=junk)
def test_any_field_of_a_task_replaced_by_junk_loads_or_raises_task_error(where, value):
    doc = copy.deepcopy(GOOD_TASK)
    node = doc
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    try:
        task = parse_task(doc, "fuzz.yaml")
    except TaskError as exc:
        assert str(exc).startswith("fuzz.yaml: field '")
        return
    assert task.duration > 0 and task.physics_steps_per_tick >= 1


@FUZZ
@given(where=st.sampled_from(TASK_PATHS))
def test_a_task_with_any_field_deleted_loads_or_raises_task_error(where):
    doc = copy.deepcopy(GOOD_TASK)
    node = doc
    for key in where[:-1]:
        node = node[key]
    del node[where[-1]]
    try:
        parse_task(doc, "fuzz.yaml")
    except TaskError as exc:
        assert "fuzz.yaml" in str(exc)


TASK_TEXT = (tasks_dir() / "pick_and_place_obstacle.yaml").read_text(encoding="utf-8")


@FUZZ
@given(cut=st.integers(min_value=0, max_value=len(TASK_TEXT)), noise=st.text(max_size=20))
def test_truncated_or_garbled_task_yaml_raises_task_error(cut, noise):
    try:
        loads_task(TASK_TEXT[:cut] + noise, "garbled.yaml")
    except TaskError as exc:
        assert "garbled.yaml" in str(exc)


@pytest.mark.parametrize("text, field", [
    ("!!python/object/apply:os.system ['true']", "(document)"),
    ("physics_step: 1.0e-300", "physics_step"),
    ("control_rate: 1.0e+300", "control_rate"),
])
def test_unsafe_or_absurd_task_values_are_refused_by_name(text, field):
    doc = TASK_TEXT + "\n" + text + "\n" if not text.startswith("!!") else text
    if not text.startswith("!!"):
        key = text.split(":")[0]
        doc = "\n".join(line for line in TASK_TEXT.splitlines() if not line.startswith(key + ":")) + "\n" + text + "\n"
    error = assert_clean_error(TaskError, lambda: loads_task(doc, "absurd.yaml"))
    assert error.field == field


def test_a_phase_of_1e308_seconds_is_refused_before_any_allocation():
    doc = copy.deepcopy(GOOD_TASK)
    doc["phases"][2]["duration"] = 1e308
    error = assert_clean_error(TaskError, lambda: parse_task(doc, "long.yaml"))
    assert error.field == "phases[2].duration"


@pytest.mark.parametrize("path", ["/nonexistent/task.yaml", "x" * 5000 + ".yaml", "a\x00b.yaml", "/"])
def test_odd_task_paths_raise_task_error(path):
    assert_clean_error(TaskError, lambda: load_task(path))


# ---------------------------------------------------------------------------- skill library
@pytest.fixture(scope="module")
def pristine_library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("fuzz_library"),
                          ["pick_and_place", "avoid_conservative", "hold", "hold_distance"]).folder


def _snapshot(folder: Path, skip: str | None = None) -> dict[str, str]:
    """sha256 of every file of the library except those of skill ``skip``."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and not (skip and p.name.startswith(skip + "."))}


@pytest.fixture()
def library_copy(pristine_library, tmp_path):
    folder = tmp_path / "library"
    shutil.copytree(pristine_library, folder)
    return folder


VICTIM = "pick_and_place"


def _load_all_or_error(folder: Path) -> None:
    library = SkillLibrary(folder, create=False)
    for name in library.names():
        try:
            library.load(name)
        except LibraryError as exc:
            assert str(folder) in str(exc)


@FUZZ
@given(field=st.sampled_from(["format", "version", "name", "kind", "role", "parameters", "arrays",
                               "arrays_sha256", "provenance"]), value=junk)
def test_junk_in_a_skill_record_raises_library_error_and_leaves_the_other_skills_alone(pristine_library, tmp_path_factory,
                                                                                    field, value):
    folder = tmp_path_factory.mktemp("lib")
    shutil.copytree(pristine_library, folder, dirs_exist_ok=True)
    before = _snapshot(folder, skip=VICTIM)
    path = folder / f"{VICTIM}.skill.json"
    record = json.loads(path.read_text(encoding="utf-8"))
    record[field] = value
    path.write_text(json.dumps(record), encoding="utf-8")
    _load_all_or_error(folder)
    assert _snapshot(folder, skip=VICTIM) == before
    for other in ("hold", "hold_distance", "avoid_conservative"):
        SkillLibrary(folder, create=False).load(other)  # still usable


@FUZZ
@given(parameter=st.sampled_from(["tau", "alpha", "beta", "alpha_k", "alpha_g"]),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4), st.none(),
                       st.lists(st.floats(), max_size=2)))
def test_invalid_dmp_parameters_raise_library_error(pristine_library, tmp_path_factory, parameter, value):
    folder = tmp_path_factory.mktemp("lib")
    shutil.copytree(pristine_library, folder, dirs_exist_ok=True)
    path = folder / f"{VICTIM}.skill.json"
    record = json.loads(path.read_text(encoding="utf-8"))
    record["parameters"][parameter] = value
    path.write_text(json.dumps(record, allow_nan=True), encoding="utf-8")
    try:
        dmp = SkillLibrary(folder, create=False).load(VICTIM)
    except LibraryError as exc:
        assert parameter in str(exc) or VICTIM in str(exc)
        return
    # a finite positive gain loads as given: whether a tick is stable is the integrator's
    # business (DMP.step splits a tick too long for the gains, e.g. alpha = 6870 at 10 ms;
    # tests/skills/test_dmp_kernels.py)
    assert dmp.fitted and np.isfinite(value)


def assert_rolls_out_finite(dmp) -> None:
    """A skill that loaded is usable: 100 steps of its roll-out stay finite."""
    dmp.reset(tau=1.0)
    for _ in range(100):
        y, yd, _ = dmp.step(0.01)
        assert np.all(np.isfinite(y)) and np.all(np.isfinite(yd))


def _rewrite_arrays(folder: Path, data: bytes) -> None:
    """Replace the victim's NPZ bytes and record the new checksum (a consistent but bad file)."""
    path = folder / f"{VICTIM}.skill.json"
    record = json.loads(path.read_text(encoding="utf-8"))
    (folder / record["arrays"]).write_bytes(data)
    record["arrays_sha256"] = hashlib.sha256(data).hexdigest()
    path.write_text(json.dumps(record), encoding="utf-8")


@FUZZ
@given(cut=st.integers(min_value=0, max_value=4000), flip=st.integers(min_value=0, max_value=3999),
       checksum_updated=st.booleans())
def test_corrupted_skill_npz_raises_library_error(pristine_library, tmp_path_factory, cut, flip, checksum_updated):
    folder = tmp_path_factory.mktemp("lib")
    shutil.copytree(pristine_library, folder, dirs_exist_ok=True)
    before = _snapshot(folder, skip=VICTIM)
    record = json.loads((folder / f"{VICTIM}.skill.json").read_text(encoding="utf-8"))
    data = bytearray((folder / record["arrays"]).read_bytes())
    data[flip % len(data)] ^= 0xFF
    data = bytes(data[:cut])
    if checksum_updated:
        _rewrite_arrays(folder, data)
    else:
        (folder / record["arrays"]).write_bytes(data)
    pristine = np.load(pristine_library / record["arrays"], allow_pickle=False)
    with np.load(io.BytesIO(data), allow_pickle=False) if _readable_npz(data) else contextlib.nullcontext() as z:
        intact = z is not None and checksum_updated and set(z.files) == set(pristine.files) and all(
            np.array_equal(z[k], pristine[k]) for k in z.files)
    if intact:
        # the flipped byte is one the zip format never reads (e.g. "version needed to extract")
        # and the checksum was updated: the same arrays load, nothing silently different
        skill = SkillLibrary(folder, create=False).load(VICTIM)
        assert np.array_equal(skill.weights, pristine["weights"])
    else:
        assert_clean_error(LibraryError, lambda: SkillLibrary(folder, create=False).load(VICTIM))
    assert _snapshot(folder, skip=VICTIM) == before


def _readable_npz(data: bytes) -> bool:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            for k in z.files:
                z[k]
        return True
    except Exception:  # noqa: BLE001 - any corruption numpy notices
        return False


@FUZZ
@given(key=st.sampled_from(["weights", "y0", "goal"]), dtype=array_dtypes,
       shape=st.lists(st.integers(min_value=0, max_value=4), max_size=3))
def test_skill_arrays_of_wrong_types_and_shapes_raise_library_error(pristine_library, tmp_path_factory, key, dtype, shape):
    folder = tmp_path_factory.mktemp("lib")
    shutil.copytree(pristine_library, folder, dirs_exist_ok=True)
    arrays = dict(np.load(folder / json.loads((folder / f"{VICTIM}.skill.json").read_text())["arrays"]))
    arrays[key] = np.zeros(shape, dtype=dtype)
    _rewrite_arrays(folder, _npz_bytes(**arrays))
    try:
        dmp = SkillLibrary(folder, create=False).load(VICTIM)
    except LibraryError as exc:
        assert key in str(exc) or VICTIM in str(exc)
        return
    assert_rolls_out_finite(dmp)  # e.g. zeros of the right shape: a valid (if dull) skill


def test_an_arrays_path_out_of_the_library_folder_is_refused(library_copy, tmp_path):
    outside = tmp_path / "outside.npz"
    outside.write_bytes(b"secret")
    path = library_copy / f"{VICTIM}.skill.json"
    record = json.loads(path.read_text(encoding="utf-8"))
    record["arrays"] = "../outside.npz"
    record["arrays_sha256"] = hashlib.sha256(b"secret").hexdigest()
    path.write_text(json.dumps(record), encoding="utf-8")
    error = assert_clean_error(LibraryError, lambda: SkillLibrary(library_copy, create=False).load(VICTIM))
    assert "arrays" in str(error)


@pytest.mark.parametrize("marker", ["[1, 2]", "\"qpdual\"", "{\"format\": \"qpdual-skill-library\", \"version\": 2}",
                                    "not json", "\udcff"])
def test_a_bad_library_marker_raises_library_error(library_copy, marker):
    (library_copy / "library.json").write_bytes(marker.encode("utf-8", "surrogateescape"))
    assert_clean_error(LibraryError, lambda: SkillLibrary(library_copy))


@FUZZ
@given(name=st.one_of(st.text(max_size=70), st.just("../escape"), st.just("a/b"), st.just("x" * 65)),
       skill=st.one_of(st.none(), st.integers(), st.text(max_size=3), st.just(object())))
def test_a_failed_save_raises_library_error_and_changes_no_file(pristine_library, tmp_path_factory, name, skill):
    from qpdual.skills.grasp_maintenance import ForceGraspSkill

    folder = tmp_path_factory.mktemp("lib")
    shutil.copytree(pristine_library, folder, dirs_exist_ok=True)
    before = _snapshot(folder)
    library = SkillLibrary(folder, create=False)
    assert_clean_error(LibraryError, lambda: library.save(name, skill))  # not a skill object
    bad_role = ForceGraspSkill(0.001, 8.0)
    assert_clean_error(LibraryError, lambda: library.save("hold_new", bad_role, role=name or "x"))
    assert _snapshot(folder) == before
    assert not list(folder.glob(".*.tmp"))


def test_saving_a_skill_with_nan_parameters_is_refused_and_changes_no_file(library_copy):
    before = _snapshot(library_copy)
    library = SkillLibrary(library_copy, create=False)
    skill = library.load("hold")
    skill.F_d = float("nan")
    assert_clean_error(LibraryError, lambda: library.save("hold", skill))
    assert _snapshot(library_copy) == before


# ---------------------------------------------------------------------------- hostile demonstration files
# Each is refused by ``qpdual learn`` in a fresh interpreter: exit 2, a message naming the file and
# the limit, under 2 s for the learn call, peak memory (ru_maxrss, imports included) under 1 GB.
_HOSTILE_RUNNER = r"""
import json, resource, sys, time, io, contextlib
from qpdual.cli import main
err = io.StringIO()
start = time.perf_counter()
with contextlib.redirect_stderr(err):
    code = main(sys.argv[1:])
elapsed = time.perf_counter() - start
print(json.dumps({"code": code, "stderr": err.getvalue(), "seconds": elapsed,
                  "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


def learn_in_subprocess(path, tmp_path, *extra):
    import os
    import subprocess
    import sys

    lib = tmp_path / "hostile_lib"
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _HOSTILE_RUNNER, "learn", "dmp", str(path), "--library", str(lib),
                          "--name", "hostile", *extra], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert not lib.exists()  # nothing written
    return result


def assert_refused(result, path, *needles):
    assert result["code"] == 2, result
    message = result["stderr"]
    assert str(path) in message and "expected" in message
    for needle in needles:
        assert needle in message, (needle, message)
    assert result["seconds"] < 2.0, result
    assert result["max_rss_mb"] < 1024.0, result
    assert "Traceback" not in message


_ROWS = "".join(f"{i * 0.01:.2f},{0.3 + i * 1e-4:.6f},0.1,0.05\n" for i in range(250))


def test_a_file_above_the_size_limit_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,x,y,z\n" + _ROWS)
        f.truncate(200 * 2**20)  # 200 MiB (sparse: the size is what counts)
    assert_refused(learn_in_subprocess(path, tmp_path), path, "max_bytes", "64 MiB", "--max-file-mb")


def test_the_size_limit_is_configurable(tmp_path):
    path = tmp_path / "small.csv"
    path.write_text("t,x,y,z\n" + _ROWS, encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path, "--max-file-mb", "0.001"), path, "max_bytes", "1048 bytes")


def test_a_broken_last_row_of_a_large_file_fails_fast_with_bounded_memory(tmp_path):
    path = tmp_path / "broken_tail.csv"
    rows = 900_000  # ~30 MB at 1 kHz over 900 s: parsed in 1 MiB chunks until the broken row
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,x,y,z\n")
        block = "".join(f"{i * 1e-4:.4f},0.3,0.1,0.05\n" for i in range(100_000))
        for _ in range(rows // 100_000):
            f.write(block)
        f.write("89.9999,0.3,oops\n")
    result = learn_in_subprocess(path, tmp_path, "--max-duration", "1e9")
    assert_refused(result, path, "row 900001")


def test_a_recording_of_hours_is_refused_at_the_first_chunk_that_says_so(tmp_path):
    path = tmp_path / "hours.csv"
    path.write_text("t,x,y,z\n" + "".join(f"{i * 30.0},0.3,0.1,0.05\n" for i in range(300)), encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path), path, "max_duration_s", "600 s")


def test_json_metadata_nested_100000_deep_is_refused_without_recursion(tmp_path):
    path = tmp_path / "deep.csv"
    path.write_text("# note: " + "[" * 50_000 + "]" * 50_000 + "\nt,x,y,z\n" + _ROWS, encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path), path, "max_line_chars")
    path2 = tmp_path / "deep2.csv"
    path2.write_text("# note: " + "[" * 30_000 + "]" * 30_000 + "\nt,x,y,z\n" + _ROWS, encoding="utf-8")
    assert_refused(learn_in_subprocess(path2, tmp_path), path2, "max_json_depth", "depth 30000")


def test_a_metadata_line_longer_than_the_line_limit_is_refused(tmp_path):
    path = tmp_path / "long_line.csv"
    path.write_text('# note: "' + "a" * 3_000_000 + '"\nt,x,y,z\n' + _ROWS, encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path), path, "line 1", "max_line_chars", "65536")


@pytest.mark.parametrize("value, needle", [("1e300", "max_position_m"), ("1e9", "max_position_m")])
def test_absurd_position_magnitudes_are_refused(tmp_path, value, needle):
    path = tmp_path / "absurd.csv"
    path.write_text("t,x,y,z\n" + _ROWS + f"2.5,{value},0.1,0.05\n", encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path), path, needle)


def test_a_move_in_millimetres_labelled_as_metres_is_refused_with_the_likely_cause(tmp_path):
    path = tmp_path / "mm.csv"
    rows = "".join(f"{i * 0.01:.2f},{-280 + i * 0.56:.3f},70.0,-30.0\n" for i in range(251))
    path.write_text('# units: {"position": "m"}\nt,x,y,z\n' + rows, encoding="utf-8")
    assert_refused(learn_in_subprocess(path, tmp_path), path, "max_position_m", "millimetres labelled as metres",
                   '"mm"')
    fixed = tmp_path / "mm_fixed.csv"
    fixed.write_text('# units: {"position": "mm"}\nt,x,y,z\n' + rows, encoding="utf-8")
    assert main_learn(fixed, tmp_path) == 0


def main_learn(path, tmp_path):
    from qpdual.cli import main

    return main(["learn", "dmp", str(path), "--library", str(tmp_path / "ok_lib"), "--name", "ok"])


def test_absurd_forces_are_refused(tmp_path):
    path = tmp_path / "force.csv"
    rows = "".join(f"{i * 0.01:.2f},{i * 1e-4:.6f},{5e6 if i == 100 else 1.0}\n" for i in range(251))
    path.write_text("t,p0,force\n" + rows, encoding="utf-8")
    from qpdual.skills.demonstrations import DemonstrationError

    error = assert_clean_error(DemonstrationError, lambda: load_demonstration(path))
    assert str(path) in str(error) and "max_force_n" in str(error)


def test_a_symlink_to_a_system_file_is_refused_without_printing_its_contents(tmp_path):
    system = Path("/etc/passwd")
    if not system.is_file():
        pytest.skip("no /etc/passwd on this system")
    link = tmp_path / "innocent.csv"
    link.symlink_to(system)
    result = learn_in_subprocess(link, tmp_path)
    assert_refused(result, link)
    message = result["stderr"].replace(str(link), "<link>")
    lines = [line for line in system.read_text(errors="replace").splitlines() if len(line) > 3]
    for line in lines:
        for piece in line.split(":"):
            if len(piece) >= 4:
                assert piece not in message, piece


def test_a_bad_cell_reached_through_a_symlink_is_not_echoed(tmp_path):
    target = tmp_path / "secret_data.csv"
    target.write_text("t,x,y,z\n" + _ROWS + "2.5,hunter2,0.1,0.05\n", encoding="utf-8")
    direct = assert_clean_error(DemonstrationError, lambda: load_demonstration(target))
    assert "'hunter2'" in str(direct)  # the file's own bad cell, named
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    through = assert_clean_error(DemonstrationError, lambda: load_demonstration(link))
    assert "hunter2" not in str(through) and "row 251" in str(through)


def test_a_text_file_named_npz_is_called_what_it_is_not_pickled_data(tmp_path):
    path = tmp_path / "text.npz"
    path.write_text("t,x,y,z\n" + _ROWS, encoding="utf-8")
    result = learn_in_subprocess(path, tmp_path)
    assert_refused(result, path, "not a zip archive")
    assert "pickle" not in result["stderr"]


def test_an_npz_that_unpacks_beyond_the_size_limit_is_refused_before_unpacking(tmp_path):
    path = tmp_path / "bomb.npz"
    buf = io.BytesIO()
    np.savez_compressed(buf, t=np.zeros(40_000_000), position=np.zeros((10, 3)))  # 320 MB of zeros, ~0.3 MB packed
    path.write_bytes(buf.getvalue())
    assert path.stat().st_size < 2**20
    assert_refused(learn_in_subprocess(path, tmp_path), path, "once unpacked", "max_bytes")


def test_python_callers_get_the_same_plausibility_checks():
    from qpdual.skills.demonstrations import Demonstration
    from qpdual.skills.dmp import learn_dmp

    t = np.linspace(0.0, 2.0, 200)
    y = np.column_stack([np.linspace(0.0, 1e300, 200), np.zeros(200)])
    error = assert_clean_error(DemonstrationError, lambda: learn_dmp(Demonstration(t=t, position=y, source="mine")))
    assert "mine" in str(error) and "max_position_m" in str(error)
