"""``python -m regnet.serve`` (``regnet-serve``): the detector as a long-lived service on the robot's computer.

A command such as ``regnet-infer`` pays for importing torch and loading the weights (about 3 s on a 2-core
CPU) on every capture; the service pays once, warms the network up on a built-in scene, and answers
requests over HTTP (FastAPI on uvicorn: HTTP and JSON reach it from any language and robot stack, ROS nodes
included, with no broker to run; zenoh or ZeroMQ would tie clients to one transport):

* ``POST /detect``: the body is an ``.npz`` archive (``numpy.savez``; no pickles) of one capture, either
  ``depth`` (H, W: integer units of ``1 / depth_scale`` metres, or float metres) with ``intrinsics``
  (fx, fy, cx, cy pixels) and optionally ``rgb`` (H, W, 3), ``mask`` (H, W) and ``segmentation`` (H, W
  instance ids), or ``points`` (N, 3) metres with optionally ``colors`` (N, 3) and ``camera_pose`` (4, 4);
  optionally ``extrinsics`` (4, 4 camera or cloud -> world, z up, table at z = 0). Query parameters:
  ``score_threshold``, ``seed``, ``top_k``, ``nms`` (true/false), ``no_table`` (true/false),
  ``depth_scale``. The answer is the JSON of ``regnet-infer --output grasps.json`` (grasps grouped by
  object, best first, each with its 4 x 4 pose, position + quaternion (x, y, z, w), width and score; the
  stages), with ``stages.seconds_request`` the server's time for the request.
* ``GET /health``: the weights, the precision and why, the device, the load and warm-up seconds.

Bad requests get a 4xx status and ``{"error": "one line naming the field or parameter"}``. Requests are
served concurrently (``--concurrency`` detector calls at a time, default 2; the detector holds no per-call
state), each answered exactly as it would be alone. :class:`regnet.io.serve_client.Client` is a small client.

Run ``regnet-serve [--host 127.0.0.1] [--port 8023] [--weights W] [--precision auto] [--views 4] ...``;
``--port 0`` takes a free port. It prints one line, ``regnet-serve: listening on http://HOST:PORT ...``,
once it answers.
"""

import asyncio
import hashlib
import hmac
import io
import json
import math
import os
import re
import socket
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

from .cli import (ArgumentParser, add_config_flags, add_gripper_flags, add_hold_flags, check_hold_flags, config_from_flags,
                  int_in, number_in, run)
from .core.inputs import InputError
from .pipeline.config import DetectorConfig

MAX_BODY = 512 * 1024 * 1024
"""The default limit of a request body, bytes (``--max-request-mb``; a 1280 x 720 uint16 depth with its rgb is
about 4.6 MB); enforced while the body is read."""

MAX_PIXELS = 4096 * 4096
"""The most pixels of a request's image (``depth``, ``rgb``, ``mask``, ``segmentation``)."""
MAX_POINTS = 10_000_000
"""The most points of a request's cloud (``points``, ``colors``)."""

ARRAYS = ("depth", "intrinsics", "rgb", "mask", "segmentation", "points", "colors", "camera_pose", "extrinsics")
"""The arrays a request's ``.npz`` may hold."""


def _flag(text: str, name: str) -> bool:
    v = text.strip().lower()
    if v in ("1", "true", "yes"):
        return True
    if v in ("0", "false", "no"):
        return False
    raise InputError(f"{name}={text}: must be true or false")


def _number(text: str, name: str, cast, ok=None, what: str = ""):
    # Python's int() and float() take "1_000", " 7 " and "١٢": a parameter is plain ASCII digits
    if not re.fullmatch(r"[+-]?[0-9]+" if cast is int else r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?", text):
        raise InputError(f"{name}={text}: must be {'an integer' if cast is int else 'a number'}")
    try:
        v = cast(text)
    except ValueError:
        raise InputError(f"{name}={text}: must be {'an integer' if cast is int else 'a number'}") from None
    if ok is not None and not ok(v):
        raise InputError(f"{name}={text}: must be {what}")
    return v


PARAMS = {
    "score_threshold": lambda t, n: _number(t, n, float),  # bounds: the config's (DETECTOR_PARAMS)
    "seed": lambda t, n: _number(t, n, int),
    "top_k": lambda t, n: _number(t, n, int),
    "depth_scale": lambda t, n: _number(t, n, float, lambda v: math.isfinite(v) and v > 0, "a positive number"),
    "nms": _flag,
    "no_table": _flag,
}
"""The query parameters of ``POST /detect`` and their parsers (a bad value: InputError naming it)."""

DETECTOR_PARAMS = ("score_threshold", "seed", "top_k", "nms")
"""The query parameters that are a request's own values of :class:`~regnet.pipeline.config.DetectorConfig`
fields (their bounds are the config's; unset, the server's ``--score-threshold`` etc. hold)."""


def parse_params(query) -> dict:
    """The ``/detect`` settings from the query parameters (a mapping of name -> text): ``depth_scale`` and
    ``no_table`` always, the :data:`DETECTOR_PARAMS` where given (checked against the config's bounds)."""
    out = {"depth_scale": 1000.0, "no_table": False}
    items = list(query.multi_items()) if hasattr(query, "multi_items") else list(query.items())
    seen = [k for k, _ in items]
    repeated = sorted({k for k in seen if seen.count(k) > 1})
    if repeated:
        raise InputError(f"query parameter {repeated[0]!r} is given {seen.count(repeated[0])} times; give it once")
    for k, v in items:
        if k not in PARAMS:
            raise InputError(f"unknown query parameter {k!r}; known: {', '.join(PARAMS)}")
        out[k] = PARAMS[k](v, k)
        problem = DetectorConfig.problem(k, out[k]) if k in DETECTOR_PARAMS else None
        if problem is not None:  # the config's bounds, the parameter named as the client wrote it
            raise InputError(f"{k}={v}: {problem}")
    return out


def check_declared_sizes(archive: zipfile.ZipFile, names: list[str]) -> None:
    """Refuses (InputError) an array of the request whose ``.npy`` header declares more than the request may
    hold: an image over :data:`MAX_PIXELS` pixels (4 channels at most), a cloud over :data:`MAX_POINTS` points,
    a small array (intrinsics, poses) over 16 values, or any other dtype than numbers and bools. Only the
    headers are read: a 49 kB archive declaring a 5000 x 5000 image, or a header claiming 80 GB, is refused
    before a byte of it is decompressed."""
    from numpy.lib import format as npy

    members = set(archive.namelist())
    for n in names:
        with archive.open(n + ".npy" if n + ".npy" in members else n) as fh:
            try:
                version = npy.read_magic(fh)
                shape, _, dtype = (npy.read_array_header_1_0(fh) if version == (1, 0) else npy.read_array_header_2_0(fh))
            except (ValueError, OSError, EOFError) as e:
                raise InputError(f"array {n!r}: not a readable .npy header ({e})") from None
        if dtype.kind not in "biuf":
            raise InputError(f"array {n!r}: dtype {dtype} (numbers or bools only)")
        count = math.prod(shape)
        if n in ("depth", "rgb", "mask", "segmentation"):
            pixels = math.prod(shape[:2]) if len(shape) >= 2 else count
            if pixels > MAX_PIXELS or count > 4 * MAX_PIXELS:
                raise InputError(f"array {n!r}: shape {tuple(shape)} is more than the {MAX_PIXELS:,} pixels a request may hold")
        elif n in ("points", "colors"):
            if count > 3 * MAX_POINTS:
                raise InputError(f"array {n!r}: shape {tuple(shape)} is more than the {MAX_POINTS:,} points a request may hold")
        elif count > 16:
            raise InputError(f"array {n!r}: shape {tuple(shape)}; at most 16 values")


def read_request(body: bytes) -> dict[str, np.ndarray]:
    """The arrays of a request body (an ``.npz`` archive without pickles); InputError naming the problem."""
    if not body:
        raise InputError("the request body is empty: send an .npz archive of the capture (numpy.savez)")
    if not body.startswith(b"PK"):
        raise InputError("the request body is not an .npz archive (numpy.savez)")
    try:
        with np.load(io.BytesIO(body), allow_pickle=False) as z:
            names = list(z.files)
            unknown = [n for n in names if n not in ARRAYS]
            if unknown:
                raise InputError(f"unknown array {unknown[0]!r} in the request; known: {', '.join(ARRAYS)}")
            check_declared_sizes(z.zip, names)  # before anything is decompressed
            return {n: z[n] for n in names}
    except InputError:
        raise
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"the request body is not a readable .npz archive ({msg})") from None


class Service:
    """The detector behind the HTTP routes: one :class:`~regnet.pipeline.detector.GraspDetector`, at most
    ``concurrency`` calls at a time."""

    def __init__(self, detector, weights: str, concurrency: int = 2):
        self.detector = detector
        self.weights = weights
        self.slots = threading.BoundedSemaphore(concurrency)
        self.info: dict = {}

    def detect(self, body: bytes, query) -> dict:
        """The ``regnet-infer --output`` JSON for one request; InputError for a bad one."""
        from .io.frame import capture_from_arrays
        from .io.grasps import grasps_json
        from .pipeline.detector import check_pose

        t0 = time.perf_counter()
        params = parse_params(query)
        with self.slots:  # decoding is inside the gate too: --concurrency bounds the memory of requests at once
            arrays = read_request(body)
            cap = capture_from_arrays(arrays.get("depth"), arrays.get("intrinsics"), params["depth_scale"],
                                      arrays.get("rgb"), arrays.get("mask"), arrays.get("segmentation"),
                                      arrays.get("points"), arrays.get("colors"))
            T = check_pose(arrays["extrinsics"], "extrinsics") if "extrinsics" in arrays else None
            T_cam = None
            if "camera_pose" in arrays:
                if "depth" in arrays:
                    raise InputError("camera_pose is for clouds: a depth image's cloud is in the camera's frame")
                T_cam = check_pose(arrays["camera_pose"], "camera_pose")
            res = self.detector(cap.points, cap.colors, T_world_input=T, score_threshold=params.get("score_threshold"),
                                top_k=params.get("top_k"), nms=params.get("nms"), seed=params.get("seed"),
                                no_table=params["no_table"], instance=cap.instance, T_input_camera=T_cam)
        st = dict(res.stages)
        st["seconds_request"] = round(time.perf_counter() - t0, 3)
        return grasps_json(res.grasps, self.detector.gripper, st, res.rank_keys, res.hold_probabilities)


BODY_IDLE_SECONDS = 30.0
"""A request body from which nothing arrives for this long is answered 408 and its connection closed."""

HEADER_SECONDS = 10.0
"""A connection whose request line and headers are not complete this long after it opened, or after its
previous response, is answered 408 and closed (a client that trickles its headers byte by byte included)."""


def header_timeout_protocol(seconds: float):
    """uvicorn's h11 protocol with a deadline on each request's headers (:data:`HEADER_SECONDS`): uvicorn
    times an idle keep-alive connection but not a request whose headers never end, so 60 connections that
    never finished their headers stayed open (issue #35). The body has its own idle limit
    (``--body-timeout``)."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    body = json.dumps({"error": f"the request's headers did not arrive within {seconds:g} s"}).encode()
    answer = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\nconnection: close\r\n"
              b"content-length: " + str(len(body)).encode() + b"\r\n\r\n" + body)

    class HeaderTimeoutProtocol(H11Protocol):
        _header_timer = None

        def _arm(self) -> None:
            if self._header_timer is None and not self.transport.is_closing():
                self._header_timer = self.loop.call_later(seconds, self._headers_too_slow)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _in_request(self) -> bool:
            return self.cycle is not None and not self.cycle.response_complete

        def _headers_too_slow(self) -> None:
            self._header_timer = None
            if not self._in_request() and not self.transport.is_closing():
                self.transport.write(answer)
                self.transport.close()

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._arm()

        def handle_events(self) -> None:
            super().handle_events()
            if self._in_request():  # the headers are complete: the body's idle limit takes over
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self._in_request():  # the next request's headers are timed from here
                self._arm()

        def connection_lost(self, exc) -> None:
            self._disarm()
            super().connection_lost(exc)

    return HeaderTimeoutProtocol


TOKEN_ENV = "REGNET_SERVE_TOKEN"
"""The environment variable that may hold the service's token instead of ``--token`` (kept out of ``ps``)."""


def create_app(service: Service, max_body: int = MAX_BODY, token: str | None = None,
               body_idle: float = BODY_IDLE_SECONDS):
    """The FastAPI application of ``service``: ``POST /detect``, ``GET /health``; every error a 4xx (or
    500) with ``{"error": one line}``."""
    from fastapi import FastAPI, Request
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse, Response
    from starlette.concurrency import run_in_threadpool
    from starlette.exceptions import HTTPException

    from .cli import one_line
    from .core.inputs import CheckpointError

    app = FastAPI(title="regnet-serve", docs_url=None, redoc_url=None, openapi_url=None)

    def error(status: int, message: str) -> JSONResponse:
        return JSONResponse({"error": one_line(Exception(message))}, status_code=status)

    expected = None if token is None else f"Bearer {token}".encode()

    @app.middleware("http")
    async def authorise(request, call_next):  # every path, before the body is read; constant-time comparison
        if expected is not None:
            given = request.headers.get("authorization", "").encode()
            if not hmac.compare_digest(given, expected):
                return error(401, "a missing or wrong token: send 'Authorization: Bearer <token>' (the server's --token)")
        return await call_next(request)

    @app.exception_handler(HTTPException)
    async def http_error(request, exc):  # 404 unknown path, 405 wrong method: one line too
        what = {404: f"no such path {request.url.path}: use POST /detect or GET /health",
                405: f"{request.method} is not allowed on {request.url.path}"}.get(exc.status_code, str(exc.detail))
        return error(exc.status_code, what)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request, exc):
        errs = exc.errors()
        first = errs[0] if errs else {}
        where = ".".join(str(x) for x in first.get("loc", ()))
        return error(422, f"{where}: {first.get('msg', 'invalid request')}")

    @app.get("/health")
    async def health():  # on the event loop, not in the detection threads: it answers at once under load
        return service.info

    @app.post("/detect")
    async def detect(request: Request):
        size = request.headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > max_body:
            return error(413, f"the request body is {int(size)} bytes; at most {max_body}")
        chunks, n = [], 0
        stream = request.stream().__aiter__()
        while True:  # a chunked body (no Content-Length) is held to the limit as it arrives; a stalled one ends
            try:
                chunk = await asyncio.wait_for(stream.__anext__(), body_idle)
            except StopAsyncIteration:
                break
            except asyncio.TimeoutError:
                return error(408, f"the request body stalled: nothing arrived for {body_idle:g} s")
            n += len(chunk)
            if n > max_body:
                return error(413, f"the request body exceeds {max_body} bytes")
            chunks.append(chunk)
        body = b"".join(chunks)
        try:
            doc = await run_in_threadpool(service.detect, body, request.query_params)
        except (InputError, CheckpointError) as e:
            return error(400, str(e))
        except Exception as e:  # noqa: BLE001  (a bug: still one line, and the server keeps serving)
            return error(500, f"internal error: {type(e).__name__}: {one_line(e)}")
        return Response(json.dumps(doc), media_type="application/json")

    return app


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="python -m regnet.serve", description="REGNet grasp detection as a long-lived HTTP service.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this computer only)")
    p.add_argument("--port", type=int_in(0, 65535), default=8023, help="TCP port (default 8023; 0: a free port, printed)")
    p.add_argument("--weights", help="checkpoint (default: the shipped weights; with --gripper panda the Panda's own)")
    p.add_argument("--device", default="cpu", help="torch device of the network: cpu, cuda, cuda:N (default cpu)")
    add_hold_flags(p, min_hold=False)
    add_gripper_flags(p)
    p.add_argument("--concurrency", type=int_in(1, 256), default=2, help="detector calls served at once, 1 to 256 (default 2)")
    p.add_argument("--threads", type=int_in(1, 1024), default=None, help="torch threads (default: torch's)")
    p.add_argument("--token", default=None,
                   help=f"require 'Authorization: Bearer TOKEN' on every request (or set {TOKEN_ENV}; needed beyond localhost)")
    p.add_argument("--body-timeout", type=number_in(0.1, 3600), default=BODY_IDLE_SECONDS, metavar="S",
                   help=f"answer 408 to a request body from which nothing arrives for S seconds (default {BODY_IDLE_SECONDS:g})")
    p.add_argument("--header-timeout", type=number_in(0.1, 3600), default=HEADER_SECONDS, metavar="S",
                   help=f"answer 408 and close a connection whose request headers are not complete S seconds after it "
                        f"opened or after its last answer (default {HEADER_SECONDS:g})")
    p.add_argument("--max-request-mb", type=int_in(1, 4096), default=MAX_BODY // 2**20,
                   help=f"the largest request body accepted, MiB (default {MAX_BODY // 2**20}; larger ones get 413 "
                        "while they are read)")
    p.add_argument("--no-warmup", action="store_true", help="skip the network's warm-up call at start-up")
    add_config_flags(p.add_argument_group("detector settings (regnet.pipeline.config.DetectorConfig)"), DetectorConfig)  # the detector's settings (a request's query parameters override some)
    return p


def ipaddress_is_loopback(address: str) -> bool:
    """Whether a bound address is this computer only (127.0.0.0/8, ::1)."""
    import ipaddress

    try:
        return ipaddress.ip_address(address.split("%")[0]).is_loopback
    except ValueError:
        return False


def _bind(host: str, port: int) -> socket.socket:
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise InputError(f"--host {host}: unknown address ({e.strerror})") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as e:
        sock.close()
        raise InputError(f"--port {port}: cannot listen on {host}:{port} ({e.strerror or e})") from None
    sock.listen(128)
    return sock


def _warmup(service: "Service") -> float:
    """One request of a built-in depth capture through the whole path (the first call pays for torch's and
    the kernels' first-use costs, and for the imports of the request and JSON code). The 320 x 240 scene is
    stretched to 1280 x 720 (each pixel repeated 4 x 3), a large camera's image, and sent twice: the arrays
    of a capture that size are then no longer the process's first (measured on the 2-core EPYC with the
    bin_toys frame: after one 320 x 240 warm-up the first two requests took 0.2-0.3 s longer than the rest,
    while the memory allocator grew its heap; after these two, 0.03-0.09 s over five runs, for 0.8 s more
    start-up)."""
    from .io.serve_client import encode_capture
    from .io.synthetic import DEPTH_INTRINSICS, depth_capture

    fx, fy, cx, cy = DEPTH_INTRINSICS
    depth = np.kron(depth_capture(0), np.ones((3, 4), np.uint16))  # (720, 1280)
    t = time.perf_counter()
    body = encode_capture(depth=depth, intrinsics=np.array([4 * fx, 3 * fy, 4 * cx + 1.5, 3 * cy + 1.0]),
                          rgb=np.full((*depth.shape, 3), 128, np.uint8))
    for _ in range(2):
        service.detect(body, {})
    return round(time.perf_counter() - t, 3)


def _body(args) -> int:
    for mod in ("fastapi", "uvicorn"):
        try:
            __import__(mod)
        except ImportError:
            raise InputError(f"regnet-serve needs {mod}: pip install \"regnet[serve]\"") from None
    check_hold_flags(args)
    gripper = None
    if args.gripper:
        from .geometry.presets import gripper_from_spec

        gripper = gripper_from_spec(args.gripper)
    token = args.token if args.token is not None else os.environ.get(TOKEN_ENV) or None
    if token is not None and (len(token) < 8 or not token.isprintable() or any(c.isspace() for c in token)):
        raise InputError("--token: at least 8 printable characters without spaces")
    sock = _bind(args.host, args.port)  # before the load: a taken port fails fast
    if token is None and not ipaddress_is_loopback(sock.getsockname()[0]):
        print(f"regnet-serve: warning: listening on {args.host} beyond this computer with no token: anyone who can "
              f"reach the port can use the detector (give --token or {TOKEN_ENV})", file=sys.stderr, flush=True)
    import torch
    import uvicorn

    from .geometry.presets import GripperMismatch, describe
    from .pipeline.detector import GraspDetector

    if args.threads:
        torch.set_num_threads(args.threads)
    t = time.perf_counter()
    try:
        det = GraspDetector.from_pretrained(args.weights, device=args.device, config=config_from_flags(DetectorConfig, args),
                                            gripper=gripper, any_gripper=args.any_gripper, hold=args.hold_model)
    except GripperMismatch as e:  # the hand is too far from the weights'
        raise InputError(f"--gripper {args.gripper}: {e.reason}") from None
    load = round(time.perf_counter() - t, 3)
    weights = str(det.weights_path)
    service = Service(det, weights, args.concurrency)
    warm = None if args.no_warmup else _warmup(service)
    digest = hashlib.sha256(Path(weights).read_bytes()).hexdigest()
    # the weights by name and digest: /health answers anyone who can reach the port, so no absolute path
    service.info = {"status": "ok", "weights": Path(weights).name, "weights_sha256": digest,
                    "device": str(det._device()), "views": det.views,
                    "batch": det.batch, "precision": det.precision.to_dict(), "seconds_load": load,
                    "seconds_warmup": warm, "torch_threads": torch.get_num_threads(),
                    "detector": det.config.to_dict(), "hold_model": det.hold_source,
                    "gripper": {"checked": describe(det.gripper), "weights": describe(det.model.gripper)}}
    host, port = sock.getsockname()[:2]
    server = uvicorn.Server(uvicorn.Config(create_app(service, args.max_request_mb * 2**20, token, args.body_timeout),
                                            http=header_timeout_protocol(args.header_timeout), log_level="warning",
                                            access_log=False))
    shown = f"[{host}]" if ":" in host else host
    print(f"regnet-serve: listening on http://{shown}:{port} (weights {weights}, precision "
          f"{det.precision.name}, load {load} s, warm-up {warm} s)", flush=True)
    server.run(sockets=[sock])
    return 0


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    return run(p, argv, _body)


if __name__ == "__main__":
    sys.exit(main())
