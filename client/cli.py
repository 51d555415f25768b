"""grasp-client: detect grasps in a point cloud or depth image on a graspd server.

    grasp-client detect scene.ply --top-k 10 --json grasps.json --render grasps.png
    grasp-client detect depth.png --intrinsics camera.json --depth-scale 1000
    grasp-client info
    grasp-client health

Exit codes: 0 ok, 2 usage or bad input (a local check or the server's INVALID_ARGUMENT),
3 server unreachable (UNAVAILABLE, DEADLINE_EXCEEDED), 1 anything else; errors are one
line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import grpc
from google.protobuf import json_format

from graspd.client.argtypes import add_version_flag, at_least
from graspd.client.formatting import SHOWN_GRASPS, describe_model_info, grasp_table
from graspd.client.render import render_grasps
from graspd.client.scene_files import InputError, load_scene, read_text
from graspd.client.sdk import DEFAULT_TARGET, ConnectionSettingError, GraspClient, GraspdError
from graspd.core.files import describe_write_error, write_text_atomic

PROG = "grasp-client"
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3
_EXIT_BY_CODE = {grpc.StatusCode.INVALID_ARGUMENT: EXIT_USAGE, grpc.StatusCode.UNAVAILABLE: EXIT_UNREACHABLE,
                 grpc.StatusCode.DEADLINE_EXCEEDED: EXIT_UNREACHABLE}


class OutputError(Exception):
    """An output file could not be written (full disk, read-only folder, ...)."""


@contextmanager
def _writing(flag: str, path: Path) -> Iterator[None]:
    try:
        yield
    except OSError as err:
        raise OutputError(describe_write_error(err, f"{flag} {path}")) from None


def main(argv: Sequence[str] | None = None) -> int:
    # gRPC core logs failed handshakes at INFO on stderr, around our one-line error; it reads
    # this when the first channel opens.
    os.environ.setdefault("GRPC_VERBOSITY", "ERROR")
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:  # argparse has printed usage or help; callers of main() get a code
        return int(exit_.code or 0)
    try:
        return args.run(args)
    except InputError as err:
        return _fail(str(err), EXIT_USAGE)
    except OutputError as err:
        return _fail(str(err), EXIT_ERROR)
    except GraspdError as err:
        return _fail(f"{args.server}: {err}", _EXIT_BY_CODE.get(err.code, EXIT_ERROR))
    except ValueError as err:  # a bad option value the SDK rejects
        return _fail(str(err), EXIT_USAGE)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)
    except BrokenPipeError:  # stdout closed early (| head); silence the flush at exit too
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_ERROR
    except Exception as err:  # the CLI promises one line, never a traceback
        return _fail(f"{type(err).__name__}: {err}", EXIT_ERROR)


def _parser() -> argparse.ArgumentParser:
    connection = argparse.ArgumentParser(add_help=False)
    connection.add_argument("--server", default=os.environ.get("GRASPD_SERVER", DEFAULT_TARGET),
                            help="gRPC target HOST:PORT (default: $GRASPD_SERVER or %(default)s)")
    connection.add_argument("--timeout", type=float, default=30.0, help="deadline per call, seconds")
    connection.add_argument("--tls", nargs="?", const=True, default=False, metavar="CA.pem",
                            help="use TLS, trusting the system roots or the given PEM root certificate")
    connection.add_argument("--tls-client-cert", type=Path, metavar="CERT.pem",
                            help="this client's certificate, for a server requiring mutual TLS")
    connection.add_argument("--tls-client-key", type=Path, metavar="KEY.pem", help="its private key")
    connection.add_argument("--token-file", type=Path, help="file holding the bearer token")
    connection.add_argument("--wait-for-server", action="store_true",
                            help="wait up to --timeout for a server that is down or restarting")
    parser = argparse.ArgumentParser(prog=PROG, description="Client of a graspd grasp detection server.")
    add_version_flag(parser)
    commands = parser.add_subparsers(dest="command", required=True)

    detect = commands.add_parser("detect", parents=[connection], help="detect grasps in a file",
                                 description="FILE: a .ply/.pcd cloud, an (N, 3) .npy of camera-frame "
                                             "points in metres, or a 16-bit depth .png with --intrinsics.")
    detect.add_argument("file", type=Path, metavar="FILE")
    detect.add_argument("--top-k", type=at_least(int, 0), default=0,
                        help="most grasps (0 = server default)")
    detect.add_argument("--min-score", type=at_least(float, 0.0), default=0.0)
    detect.add_argument("--max-width", type=at_least(float, 0.0), default=0.0,
                        help="widest gripper opening, metres (0 = the server gripper's)")
    detect.add_argument("--no-collision", action="store_true", help="skip the server's collision check")
    detect.add_argument("--balanced", action="store_true", help="graspable balance sampling")
    detect.add_argument("--seeds", type=at_least(int, 0), default=0,
                        help="seed points the network samples (0 = the server's default; more: better, "
                             "slower)")
    detect.add_argument("--grasps-per-seed", type=at_least(int, 0), default=0,
                        help="in-plane angles per seed, 45 degrees apart (0 = the server's default)")
    detect.add_argument("--intrinsics", type=Path, metavar="JSON",
                        help="camera intrinsics of a depth .png: width, height, fx, fy, cx, cy")
    detect.add_argument("--depth-scale", type=float, default=1000.0, help="depth .png units per metre")
    detect.add_argument("--json", type=Path, metavar="OUT", help="write the grasps as JSON ('-' = stdout)")
    detect.add_argument("--npy", type=Path, metavar="OUT", help="write the grasps as a graspnetAPI .npy")
    detect.add_argument("--render", type=Path, metavar="OUT.png", help="draw the cloud and the top grasps")
    detect.add_argument("--show", action="store_true",
                        help="open a 3D viewer of the cloud and the top grasps (needs open3d and a display)")
    detect.set_defaults(run=_detect)

    info = commands.add_parser("info", parents=[connection], help="describe the server's models")
    info.add_argument("--json", type=Path, metavar="OUT", help="write the model info as JSON ('-' = stdout)")
    info.set_defaults(run=_info)

    health = commands.add_parser("health", parents=[connection],
                                 help="exit 0 only when the server is SERVING")
    health.add_argument("--service", default="", help="service name (default: the whole server)")
    health.set_defaults(run=_health)
    return parser


# -- commands --------------------------------------------------------------------------------
def _detect(args: argparse.Namespace) -> int:
    scene = load_scene(args.file, args.intrinsics)
    options = {"top_k": args.top_k, "min_score": args.min_score, "max_width": args.max_width,
               "collision": not args.no_collision, "balanced": args.balanced, "request_id": args.file.name,
               "num_seeds": args.seeds, "grasps_per_seed": args.grasps_per_seed}
    with _client(args) as client:
        try:
            if scene.points is not None:
                detection = client.detect_points(scene.points, scene.rgb, **options)
            else:
                detection = client.detect_depth(scene.depth, scene.intrinsics, depth_scale=args.depth_scale,
                                                **options)
        except ValueError as err:  # wire.py's local check of the file's contents, before any call
            raise InputError(f"{args.file}: {err}") from None
    if args.json is not None:
        with _writing("--json", args.json):
            _write_json(args.json, detection.to_json_dict())
    if args.npy is not None:
        with _writing("--npy", args.npy):
            detection.grasps.save_npy(args.npy)
    shown = detection.grasps[:SHOWN_GRASPS]
    cloud = scene.cloud(args.depth_scale) if args.render is not None or args.show else None
    if args.render is not None:
        with _writing("--render", args.render):
            render_grasps(cloud, shown, args.render)
    if args.show:
        from graspd.client.viewer import show_grasps  # open3d: only for --show

        try:
            show_grasps(cloud, shown, title=str(args.file))
        except RuntimeError as err:
            raise OutputError(f"--show: {err}") from None
    if str(args.json) != "-":
        print(grasp_table(detection))
    return EXIT_OK


def _info(args: argparse.Namespace) -> int:
    with _client(args) as client:
        info = client.model_info()
    if args.json is not None:
        with _writing("--json", args.json):
            _write_json(args.json, json_format.MessageToDict(info, preserving_proto_field_name=True,
                                                             always_print_fields_with_no_presence=True))
    if str(args.json) != "-":
        print(describe_model_info(info))
    return EXIT_OK


def _health(args: argparse.Namespace) -> int:
    with _client(args) as client:
        status = client.health(args.service)
    print(status)
    return EXIT_OK if status == "SERVING" else EXIT_ERROR


CONNECTION_FLAGS = {"tls": "--tls", "client_cert": "--tls-client-cert", "client_key": "--tls-client-key",
                    "timeout": "--timeout", "token": "--token-file"}


def _client(args: argparse.Namespace) -> GraspClient:
    token = None
    if args.token_file is not None:
        token = read_text(args.token_file, "--token-file").strip()
        if not token:
            raise InputError(f"--token-file {args.token_file}: the file is empty")
    try:
        return GraspClient(args.server, timeout=args.timeout, tls=args.tls, client_cert=args.tls_client_cert,
                           client_key=args.tls_client_key, token=token, wait_for_server=args.wait_for_server)
    except ConnectionSettingError as err:  # the SDK checks them; the message names the flag
        raise InputError(f"{CONNECTION_FLAGS[err.field]}: {err.reason}") from None


# -- output ----------------------------------------------------------------------------------
def _write_json(path: Path, data: dict[str, Any]) -> None:
    text = json.dumps(data, indent=2)
    if str(path) == "-":
        print(text)
    else:
        write_text_atomic(path, text + "\n")


def _fail(message: str, code: int) -> int:
    print(f"{PROG}: {' '.join(message.split())}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
