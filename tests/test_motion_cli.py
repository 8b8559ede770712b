"""`python -m telegate_jax.motion`: info, convert, check-fk, plot and its error handling."""

import subprocess
import sys

import numpy as np

from telegate_jax.motion.__main__ import main


def test_check_fk_on_the_datasets_own_npz(g1_moves, capsys):
    rc = main(["check-fk", str(g1_moves / "csv" / "M_ShortMove14.csv"),
               str(g1_moves / "npz" / "M_ShortMove14.npz")])
    assert rc == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("max body position error:")
    assert float(last.split()[-2]) < 1e-3


def test_info_lists_every_clip_and_a_summary(g1_moves, capsys):
    files = sorted((g1_moves / "csv").glob("J_Dance1*.csv"))[:3]
    assert main(["info", *map(str, files), "--fps", "60"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if line.startswith("J_Dance")]
    assert len(rows) == 3 and all(" dance " in r for r in rows)
    assert out[-1].startswith("3 clips,")


def test_convert_to_50hz_and_refuse_overwrite(g1_moves, tmp_path, capsys):
    src = g1_moves / "csv" / "M_ShortMove14.csv"
    out = tmp_path / "m.npz"
    assert main(["convert", str(src), str(out), "--fps", "60"]) == 0
    z = np.load(out)
    assert float(z["fps"][0]) == 50.0 and z["body_pos_w"].shape[1:] == (30, 3)
    before = out.read_bytes()
    assert main(["convert", str(src), str(out), "--fps", "60"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert out.read_bytes() == before


def test_plot_writes_a_png(g1_moves, tmp_path):
    out = tmp_path / "p.png"
    assert main(["plot", str(g1_moves / "csv" / "M_ShortMove14.csv"), "--fps", "60",
                 "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_file_exits_2_with_one_line_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n4,5,6\n")
    proc = subprocess.run([sys.executable, "-m", "telegate_jax.motion", "info", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"error: {bad}: columns: expected 36 (root xyz, "
                                                "quat xyzw, 29 joints), got 3"]


def test_packed_clips_read_back_as_the_source(g1_moves, tmp_path):
    """bench/pack_motions.py (the GPU machine's compact clips): same clip within float32."""
    from conftest import bench_module

    from telegate_jax.motion import formats

    sources = [g1_moves / "csv" / "M_ShortMove14.csv", g1_moves / "csv" / "J_ShortDance16_JazzWalk.csv"]
    written = bench_module("pack_motions").pack(sources, tmp_path, fps=60, category="dance")
    assert [p.name for p in written] == ["J_ShortDance16_JazzWalk.npz"]  # karate left out
    group = bench_module("pack_motions").pack(sources, tmp_path / "g", fps=60, group="dance_fight")
    assert [p.name for p in group] == ["M_ShortMove14.npz", "J_ShortDance16_JazzWalk.npz"]
    packed, source = formats.load_clip(written[0]), formats.load_clip(sources[1], fps=60)
    assert packed.fps == source.fps and packed.body_pos_w.shape == source.body_pos_w.shape
    np.testing.assert_allclose(packed.body_pos_w, source.body_pos_w, atol=1e-5)
    np.testing.assert_allclose(packed.joint_pos, source.joint_pos, atol=1e-6)


def _row():
    return [0.0, 0.0, 0.78, 0.0, 0.0, 0.0, 1.0] + [0.0] * 29


def test_bad_inputs_name_the_file_and_what_is_wrong(tmp_path, capsys):
    """Each bad input gives exit 2 and one line naming the file: no traceback, no numpy
    hint, no warning before the error."""
    empty_npz = tmp_path / "empty.npz"
    empty_npz.write_bytes(b"")
    text_npz = tmp_path / "text.npz"
    text_npz.write_text("not a zip archive")
    empty_csv = tmp_path / "empty.csv"
    empty_csv.write_text("")
    ragged = tmp_path / "ragged.csv"
    ragged.write_text(",".join(map(str, _row())) + "\n1,2\n")
    cases = [(["info", str(empty_npz)], f"{empty_npz}: npz: empty file"),
             (["info", str(text_npz)], f"{text_npz}: npz: not an npz archive"),
             (["info", str(empty_csv)], f"{empty_csv}: rows: empty"),
             (["info", str(ragged)], f"{ragged}: rows: not a numeric CSV"),
             (["convert", str(tmp_path), str(tmp_path / "x.npz")], f"{tmp_path}: file: a folder")]
    for argv, want in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {want}"), (argv, err)
        assert "usecols" not in err[0] and "pickled" not in err[0]


def test_check_fk_refuses_a_reference_of_another_robot(tmp_path, capsys):
    clip = tmp_path / "walk.csv"
    np.savetxt(clip, np.array([_row()] * 30), delimiter=",")
    ref = tmp_path / "ref23.npz"
    np.savez(ref, fps=np.array([50.0]), joint_pos=np.zeros((30, 23)), body_pos_w=np.zeros((30, 30, 3)),
             body_quat_w=np.zeros((30, 30, 4)))
    assert main(["check-fk", str(clip), str(ref), "--fps", "50"]) == 2
    assert f"{ref}: joint_pos: DoF count: expected 29" in capsys.readouterr().err


def test_a_clip_shorter_than_the_observation_window_is_refused(tmp_path):
    from telegate_jax.motion import formats, library
    from telegate_jax.motion.formats import MotionFormatError

    short = tmp_path / "walk_short.csv"
    np.savetxt(short, np.array([_row()] * 2), delimiter=",")
    clip = formats.load_clip(short, fps=50, category="walk")
    try:
        library.build_library([clip])
    except MotionFormatError as exc:
        assert str(exc).startswith(f"{short}: frames: 2 frames") and "at least 21" in str(exc)
    else:
        raise AssertionError("a 2-frame clip was accepted")
    assert not library.is_library_file(tmp_path / "missing.npz")
    empty = tmp_path / "e.npz"
    empty.write_bytes(b"")
    assert not library.is_library_file(empty)      # no EOFError: the reader names the problem


CLIS = ["telegate_jax.train", "telegate_jax.evaluate", "telegate_jax.export", "telegate_jax.deploy",
        "telegate_jax.teleop", "telegate_jax.teleop.send", "telegate_jax.render", "telegate_jax.motion",
        "telegate_jax.plots", "telegate_jax.envs.bench"]


def test_every_cli_answers_help_with_exit_0():
    """--help exits 0 on every CLI, and the usage line names the command to type."""
    import pytest

    failures = []
    for module in CLIS:
        proc = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True,
                              timeout=300)
        want = "flags:" if module == "telegate_jax.train" else f"usage: python -m {module}"
        if proc.returncode != 0 or want not in proc.stdout:
            failures.append((module, proc.returncode, proc.stdout[:200], proc.stderr[-300:]))
    if failures:
        pytest.fail(str(failures))


def test_slim_wheels_drops_the_unused_files_and_their_record_lines(tmp_path):
    """bench/slim_wheels.py (`make gpu-prep`): the listed files leave the wheel and its
    RECORD; every other file stays byte for byte."""
    import zipfile

    from conftest import bench_module

    wheel = tmp_path / "mujoco-0.0-py3-none-any.whl"
    files = {"mujoco/__init__.py": b"x = 1\n", "mujoco/_render.so": b"\x00" * 100,
             "mujoco/experimental/studio/big.wasm": b"w" * 1000,
             "mujoco/_render_filament.so": b"f" * 500,
             "mujoco/mjx/test_data/model.xml": b"<mujoco/>",
             "mujoco/mjx/_src/io.py": b"def put_model(): pass\n"}
    record = "".join(f"{name},sha256=abc,{len(data)}\n" for name, data in files.items())
    with zipfile.ZipFile(wheel, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr("mujoco-0.0.dist-info/RECORD", record + "mujoco-0.0.dist-info/RECORD,,\n")
    assert bench_module("slim_wheels").main([str(wheel)]) == 0
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        kept = {"mujoco/__init__.py", "mujoco/_render.so", "mujoco/mjx/_src/io.py"}
        assert names == kept | {"mujoco-0.0.dist-info/RECORD"}
        assert all(z.read(n) == files[n] for n in kept)
        listed = {ln.split(",")[0] for ln in z.read("mujoco-0.0.dist-info/RECORD").decode().split()}
        assert listed == kept | {"mujoco-0.0.dist-info/RECORD"}
    assert bench_module("slim_wheels").main([str(tmp_path / "missing.whl")]) == 1
