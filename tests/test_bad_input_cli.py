"""Issue 14 at the command line: one error line (traceback only with --debug), outputs as a transaction,
an output equal to an input refused, project outputs inside the out folder, strict JSON written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bimloc_addon import cli
from bimloc_addon.errors import InputError, OutputError, describe
from bimloc_addon.fileio import output_transaction, write_json, write_text
from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.project import load_project
from bimloc_addon.transforms import make_pose

INTR = '{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240}'


def _traj(n=8):
    ts = 1.0 + 0.1 * np.arange(n)
    return Trajectory(ts, np.array([make_pose(np.eye(3), [0.1 * k, 0.0, 0.0]) for k in range(n)]))


def _strict(text: str):
    def bad(name):
        raise ValueError(name)

    return json.loads(text, parse_constant=bad)


def test_describe_names_the_path_and_reason(tmp_path):
    try:
        open(tmp_path / "missing" / "x.json")
    except OSError as exc:
        line = describe(exc)
    assert str(tmp_path / "missing" / "x.json") in line and "No such file" in line
    assert "internal error, ValueError: boom" in describe(ValueError("boom"))
    assert describe(InputError("k.json:3: bad")) == "k.json:3: bad"


def test_output_directory_is_one_line_and_debug_prints_the_traceback(tmp_path, capsys):
    k = tmp_path / "K.json"
    k.write_text(INTR)
    assert cli.main(["camera-info", str(k), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bimloc camera-info: error: {tmp_path}: cannot write the output: it is a directory"]
    assert cli.main(["camera-info", str(k), "--out", str(tmp_path), "--debug"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and err.strip().splitlines()[-1].startswith(
        "bimloc camera-info: error: "
    )
    assert cli.main(["camera-info", str(k), "--out", str(k / "K2.json")]) == 1  # a folder that is a file
    assert "cannot create its folder" in capsys.readouterr().err


def test_transaction_replaces_all_or_nothing(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.txt"
    a.write_text("old a")
    b.write_text("old b")
    with pytest.raises(InputError):
        with output_transaction():
            write_json(a, {"new": 1})
            write_text(b, "new b")
            assert a.read_text() == "old a"  # nothing replaced until the end
            raise InputError("the second step failed")
    assert (a.read_text(), b.read_text()) == ("old a", "old b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.txt"]  # no temporaries left
    with output_transaction():
        write_json(a, {"new": 1})
        with output_transaction():  # nested: joins the outer one
            write_text(b, "new b")
        assert b.read_text() == "old b"
    assert json.loads(a.read_text()) == {"new": 1} and b.read_text() == "new b"


def test_align_failing_late_replaces_no_output(tmp_path, capsys):
    src = tmp_path / "cloud.xyz"
    src.write_text("".join(f"{x} {y} {z}\n" for x, y, z in np.random.default_rng(0).random((30, 3))))
    pairs = tmp_path / "pairs.json"
    pts = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    pairs.write_text(json.dumps({"pairs": [{"source": p, "target": [p[0] + 1, p[1], p[2]]} for p in pts]}))
    write_tum(tmp_path / "traj.txt", _traj())
    out = tmp_path / "T.json"
    out.write_text("the user's transform")
    # --trajectory without --trajectory-out fails after TRANSFORM.json was produced
    rc = cli.main(
        [
            "align",
            "--source",
            str(src),
            "--target",
            str(src),
            "--pairs",
            str(pairs),
            "--trajectory",
            str(tmp_path / "traj.txt"),
            "--out",
            str(out),
        ]
    )
    assert rc == 1 and "--trajectory needs --trajectory-out" in capsys.readouterr().err
    assert out.read_text() == "the user's transform"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_output_equal_to_an_input_is_refused_before_work(tmp_path, capsys):
    write_tum(tmp_path / "ref.txt", _traj())
    write_tum(tmp_path / "est.txt", _traj())
    before = (tmp_path / "ref.txt").read_bytes()
    rc = cli.main(
        [
            "evaluate",
            "--ref",
            str(tmp_path / "ref.txt"),
            "--est",
            str(tmp_path / "est.txt"),
            "--out",
            str(tmp_path / "ref.txt"),
        ]
    )
    assert rc == 1 and (tmp_path / "ref.txt").read_bytes() == before
    assert "--out" in (err := capsys.readouterr().err) and "is the input --ref" in err
    with pytest.raises(OutputError, match="same file"):
        cli.check_outputs(
            cli.argparse.Namespace(out=str(tmp_path / "x.txt"), trajectory_out=str(tmp_path / "x.txt"))
        )


def test_number_options_must_be_finite(tmp_path, capsys):
    write_tum(tmp_path / "t.txt", _traj())
    rc = cli.main(
        [
            "evaluate",
            "--ref",
            str(tmp_path / "t.txt"),
            "--est",
            str(tmp_path / "t.txt"),
            "--delta",
            "nan",
            "--out",
            str(tmp_path / "R.json"),
        ]
    )
    assert rc == 1 and "--delta must be a finite number" in capsys.readouterr().err
    rc = cli.main(
        [
            "align",
            "--source",
            str(tmp_path / "t.txt"),
            "--target",
            str(tmp_path / "t.txt"),
            "--icp",
            "--voxels",
            "0",
            "--out",
            str(tmp_path / "T.json"),
        ]
    )
    assert rc == 1 and "--voxels must be numbers > 0" in capsys.readouterr().err


def test_results_are_strict_json(tmp_path):
    write_tum(tmp_path / "one.txt", _traj(1))
    out = tmp_path / "R.json"
    assert (
        cli.main(
            [
                "evaluate",
                "--ref",
                str(tmp_path / "one.txt"),
                "--est",
                str(tmp_path / "one.txt"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    res = _strict(out.read_text())  # no NaN/Infinity tokens
    assert res["pairs"] == 1 and res["rpe_trans_m"]["rmse"] is None and res["ate_trans_m"]["max"] == 0.0


def test_bim_map_refuses_another_suffix_before_work(tmp_path, capsys):
    ifc = tmp_path / "m.ifc"
    ifc.write_text("ISO-10303-21;\n")  # never opened: the suffix is checked first
    assert cli.main(["bim-map", str(ifc), "--out", str(tmp_path / "map.pcd")]) == 1
    assert "a BIMLoc map is a PLY file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.ifc"]


@pytest.mark.parametrize(
    "steps,match",
    [
        ('out = "../../escape.json"', "must stay inside the project's out folder"),
        ('out = "/tmp/elsewhere.json"', "must stay inside the project's out folder"),
        (
            'out = "K.json"\n[[step]]\nrun = "camera-info"\nrealsense_d435i = true\nout = "sub/../K.json"',
            r"step\[1\].out writes the same path",
        ),
    ],
)
def test_project_outputs_stay_inside_and_distinct(tmp_path, steps, match):
    p = tmp_path / "p.toml"
    p.write_text(f'[project]\nout = "o"\n[[step]]\nrun = "camera-info"\nrealsense_d435i = true\n{steps}\n')
    with pytest.raises(InputError, match=match):
        load_project(p)


def test_clouds_that_crashed_open3d_are_refused_in_a_subprocess(tmp_path):
    """The three-line PLY and the PCD naming normal_y without normal_x once killed the process (and
    Blender); the 400 M-vertex header took 77 s and 20 GB. Read in a child process, which must survive."""
    files = {
        "three.ply": b"ply\nformat ascii 1.0\ncomment\n",
        "normal_y.pcd": b"VERSION .7\nFIELDS x y z normal_y\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        b"WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 0\n4 5 6 1\n",
        "huge.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 400000000\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + b"\0" * 12,
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    script = (
        "import sys\nfrom bimloc_addon.formats.clouds import read_cloud\n"
        "from bimloc_addon.lidar.scans import read_scan_file\nfrom bimloc_addon.errors import InputError\n"
        "for p in sys.argv[1:]:\n"
        "    for read in (read_cloud, read_scan_file):\n        try:\n            read(p)\n"
        "            print('read', p)\n        except InputError as e:\n            print('error', e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script, *(str(tmp_path / n) for n in files)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 6 and all(ln.startswith("error") for ln in lines), lines
    assert "end_header" in lines[0] and "normal_y without normal_x" in lines[2] and "truncated" in lines[4]


def test_rtabmap_db_blob_cannot_allocate_beyond_its_nodes(tmp_path):
    import sqlite3
    import struct
    import zlib

    from bimloc_addon.formats.trajectory import read_rtabmap_db, write_rtabmap_db

    db = tmp_path / "map.db"
    write_rtabmap_db(db, _traj(), optimized=_traj())
    bomb = zlib.compress(b"\0" * 50_000_000) + struct.pack("<3i", 1, 12, 5)  # 48 kB unpacking to 50 MB
    con = sqlite3.connect(db)
    con.execute("UPDATE Admin SET opt_poses = ?", (bomb,))
    con.execute("UPDATE Node SET stamp = 'noon' WHERE id = 3")
    con.commit()
    con.close()
    with pytest.raises(InputError, match="Node 3: stamp must be a finite number"):
        read_rtabmap_db(db)
    con = sqlite3.connect(db)
    con.execute("UPDATE Node SET stamp = 1.2 WHERE id = 3")
    con.commit()
    con.close()
    with pytest.raises(InputError, match="opt_poses unpacks to more than the 384 bytes its nodes need"):
        read_rtabmap_db(db)
