"""grasp-client against a real grasp-server over loopback, called in-process through main()."""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from graspd.client.cli import main
from graspd.core.grasp_set import GraspSet

from ..live_server import free_port, table_scene
from .test_sdk import CAMERA, box_on_a_plane_depth

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
GRASP_KEYS = {"score", "width", "height", "depth", "position", "quaternion_xyzw", "rotation", "approach",
              "object_id"}


@dataclass(frozen=True)
class Outputs:
    json: Path
    npy: Path
    png: Path

    @property
    def flags(self) -> list[str]:
        return ["--json", str(self.json), "--npy", str(self.npy), "--render", str(self.png)]


@pytest.fixture
def outputs(tmp_path) -> Outputs:
    return Outputs(tmp_path / "grasps.json", tmp_path / "grasps.npy", tmp_path / "grasps.png")


def check_outputs(outputs: Outputs, top_k: int) -> dict:
    result = json.loads(outputs.json.read_text())
    assert set(result) == {"grasps", "model", "timing_ms", "frame_id", "request_id"}
    assert result["model"]["name"] == "tiny-server" and result["model"]["version"]
    assert result["frame_id"] == "camera" and result["timing_ms"]["total"] > 0
    grasps = result["grasps"]
    assert 0 < len(grasps) <= top_k
    for g in grasps:
        assert set(g) == GRASP_KEYS
        assert len(g["position"]) == 3 and len(g["quaternion_xyzw"]) == 4 and len(g["approach"]) == 3
        assert np.asarray(g["rotation"]).shape == (3, 3)
        assert np.linalg.norm(g["quaternion_xyzw"]) == pytest.approx(1.0, abs=1e-5)
        np.testing.assert_allclose(np.asarray(g["rotation"])[:, 0], g["approach"], atol=1e-6)
        assert isinstance(g["object_id"], int)
    scores = [g["score"] for g in grasps]
    assert scores == sorted(scores, reverse=True)

    saved = GraspSet.from_npy(outputs.npy)
    assert saved.array.shape == (len(grasps), 17)
    np.testing.assert_allclose(saved.scores, scores, rtol=1e-6)
    np.testing.assert_allclose(saved.translations, [g["position"] for g in grasps], atol=1e-6)

    assert outputs.png.read_bytes()[:8] == PNG_SIGNATURE
    return result


def test_detect_npy(grasp_server, tmp_path, outputs, capsys):
    cloud = tmp_path / "scene.npy"
    np.save(cloud, table_scene())
    # --no-collision: an untrained model's grasps may all collide, and the outputs need some.
    code = main(["detect", str(cloud), "--server", grasp_server.target, "--top-k", "8", "--no-collision",
                 "--timeout", "60", *outputs.flags])
    out, err = capsys.readouterr()
    assert code == 0, err
    result = check_outputs(outputs, top_k=8)
    assert result["request_id"] == "scene.npy"
    lines = out.splitlines()
    assert lines[0].startswith(f"{len(result['grasps'])} grasps from tiny-server")
    assert lines[1].split()[:3] == ["rank", "score", "width"]
    assert lines[2].split()[0] == "1"


def test_detect_ply_with_open3d(grasp_server, tmp_path, outputs, capsys):
    o3d = pytest.importorskip("open3d")
    points = table_scene(seed=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.colors = o3d.utility.Vector3dVector(np.full((len(points), 3), 0.5))
    path = tmp_path / "scene.ply"
    assert o3d.io.write_point_cloud(str(path), cloud)
    code = main(["detect", str(path), "--server", grasp_server.target, "--top-k", "5", "--no-collision",
                 "--timeout", "60", *outputs.flags])
    assert code == 0, capsys.readouterr().err
    check_outputs(outputs, top_k=5)


def test_detect_depth_png_with_intrinsics(grasp_server, tmp_path, outputs, capsys):
    image = pytest.importorskip("PIL.Image")
    depth = tmp_path / "depth.png"
    image.fromarray(box_on_a_plane_depth()).save(depth)
    intrinsics = tmp_path / "camera.json"
    intrinsics.write_text(json.dumps(CAMERA.to_dict()))
    code = main(["detect", str(depth), "--intrinsics", str(intrinsics), "--depth-scale", "1000",
                 "--server", grasp_server.target, "--top-k", "4", "--no-collision", "--timeout", "60",
                 *outputs.flags])
    assert code == 0, capsys.readouterr().err
    check_outputs(outputs, top_k=4)


def test_info(grasp_server, tmp_path, capsys):
    out_json = tmp_path / "info.json"
    assert main(["info", "--server", grasp_server.target, "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "grasp: tiny-server" in out and "gripper" in out and "max_points" in out and "max_seeds" in out
    info = json.loads(out_json.read_text())
    assert {m["kind"] for m in info["models"]} >= {"grasp"}
    assert info["limits"]["max_grasps"] > 0


def test_invalid_argument_from_the_server_exits_2(grasp_server, tmp_path, capsys):
    cloud = tmp_path / "scene.npy"
    np.save(cloud, table_scene())
    assert main(["detect", str(cloud), "--server", grasp_server.target, "--max-width", "5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"grasp-client: {grasp_server.target}: INVALID_ARGUMENT: max_gripper_width:")
    assert err.count("\n") == 1
    assert main(["detect", str(cloud), "--server", grasp_server.target, "--seeds", "100000"]) == 2
    assert "INVALID_ARGUMENT: num_seeds: 100000 exceeds" in capsys.readouterr().err
    assert main(["detect", str(cloud), "--server", grasp_server.target, "--grasps-per-seed", "9"]) == 2
    assert "INVALID_ARGUMENT: grasps_per_seed: 9 exceeds" in capsys.readouterr().err


def test_health(grasp_server, capsys):
    assert main(["health", "--server", grasp_server.target]) == 0
    assert capsys.readouterr().out.strip() == "SERVING"


def test_the_server_flag_defaults_to_graspd_server(grasp_server, monkeypatch, capsys):
    monkeypatch.setenv("GRASPD_SERVER", grasp_server.target)
    assert main(["health"]) == 0


def test_bearer_token_from_a_file(start_server, tmp_path, capsys):
    token = tmp_path / "token"
    token.write_text("cli-token\n")
    server = start_server("--token-file", str(token))
    assert main(["info", "--server", server.target]) == 1
    assert capsys.readouterr().err.startswith(f"grasp-client: {server.target}: UNAUTHENTICATED:")
    assert main(["info", "--server", server.target, "--token-file", str(token)]) == 0


@pytest.mark.parametrize("make_input, message", [
    (lambda d: d / "missing.npy", "missing.npy: no such file"),
    (lambda d: _write(d / "flat.npy", np.zeros((4, 2))), r"flat.npy: expected an \(N, 3\) array"),
    (lambda d: _write(d / "nan.npy", np.full((4, 3), np.nan)), "nan.npy: point_cloud.xyz: 4 points are NaN"),
    (lambda d: _write(d / "depth.png", None), "depth.png: a depth .png needs --intrinsics"),
    (lambda d: _write(d / "scene.txt", None), "scene.txt: unknown input type '.txt'"),
])
def test_bad_inputs_exit_2_with_one_line(make_input, message, tmp_path, capsys):
    path = make_input(tmp_path)
    # Local problems fail before any connection: no server is needed, and none listens here.
    code = main(["detect", str(path), "--server", f"127.0.0.1:{free_port()}", "--timeout", "2"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("grasp-client: ") and err.count("\n") == 1
    assert err[len("grasp-client: "):].startswith(str(tmp_path))
    assert re.search(message, err), err


def _write(path, array):
    if array is None:
        path.write_bytes(b"not data")
    else:
        np.save(path, array)
    return path


def test_usage_errors_exit_2(capsys):
    assert main(["detect"]) == 2
    assert main(["detect", "x.npy", "--top-k", "-1"]) == 2
    assert main([]) == 2
    assert "usage:" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["health"], ["info"], ["detect", "{cloud}"]])
def test_a_down_server_exits_3_quickly(command, tmp_path, capsys):
    cloud = tmp_path / "scene.npy"
    np.save(cloud, table_scene())
    target = f"127.0.0.1:{free_port()}"
    start = time.monotonic()
    code = main([c.format(cloud=cloud) for c in command] + ["--server", target, "--timeout", "2"])
    elapsed = time.monotonic() - start
    err = capsys.readouterr().err
    assert code == 3
    assert err.startswith(f"grasp-client: {target}: ") and err.count("\n") == 1
    assert "UNAVAILABLE" in err or "DEADLINE_EXCEEDED" in err
    assert elapsed < 4.0


def test_outputs_on_full_and_read_only_disks_fail_in_one_line(grasp_server, small_disks, tmp_path, capsys):
    from graspd.training.train_cli import main as train_main

    full, read_only = small_disks
    cloud = tmp_path / "scene.npy"
    np.save(cloud, table_scene())
    for flag, folder, reason in (("--json", full, "No space left on device"),
                                 ("--npy", read_only, "Read-only file system")):
        target = folder / "grasps.out"
        code = main(["detect", str(cloud), "--server", grasp_server.target, "--no-collision",
                     "--timeout", "60", flag, str(target)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 1 and err == [f"grasp-client: {flag} {target}: cannot write: {reason}"]
    # A training run checks its --out before it starts.
    assert train_main(["--data", str(tmp_path), "--config", "erf-cpu", "--out", str(read_only / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"grasp-train: --out {read_only / 'run'}: cannot write: Read-only file system"]
    assert [p.name for p in full.rglob("*") if p.is_file()] == ["filler"]  # nothing half-written


def test_show_without_a_display_says_so_in_one_line(grasp_server, tmp_path, monkeypatch, capsys):
    pytest.importorskip("open3d")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    cloud = tmp_path / "scene.npy"
    np.save(cloud, table_scene())
    code = main(["detect", str(cloud), "--server", grasp_server.target, "--no-collision", "--show"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("grasp-client: --show: no display")


@pytest.mark.parametrize("flags, message", [
    (["--tls", "--tls-client-cert", "{d}/c.pem"], "--tls-client-cert: needs the client key too"),
    (["--tls", "--tls-client-key", "{d}/k.pem"], "--tls-client-key: needs the client certificate too"),
    (["--tls-client-cert", "{d}/c.pem", "--tls-client-key", "{d}/k.pem"],
     "--tls-client-cert: a client certificate needs TLS"),
    (["--tls", "{d}/missing-ca.pem"], "--tls: {d}/missing-ca.pem: no such file"),
    (["--tls", "--tls-client-cert", "{d}/c.pem", "--tls-client-key", "{d}/none.pem"],
     "--tls-client-key: {d}/none.pem: no such file"),
    (["--timeout", "-5"], "--timeout: must be a number of seconds > 0, got -5.0"),
    (["--token-file", "{d}/two-lines"], "--token-file: may hold only printable ASCII characters (a header "
                                        "value cannot carry a newline or control character)"),
])
def test_bad_connection_flags_exit_2_naming_the_flag(flags, message, tmp_path, capsys):
    # The SDK checks the settings (ConnectionSettingError names its argument); the CLI names the flag.
    (tmp_path / "c.pem").write_text("cert")
    (tmp_path / "k.pem").write_text("key")
    (tmp_path / "two-lines").write_text("first\nsecond\n")
    flags = [f.format(d=tmp_path) for f in flags]
    assert main(["info", "--server", f"127.0.0.1:{free_port()}", "--timeout", "2", *flags]) == 2
    assert capsys.readouterr().err.strip() == f"grasp-client: {message.format(d=tmp_path)}"
