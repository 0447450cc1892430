"""A small client of ``regnet-serve`` (standard library only: no torch, no HTTP package)::

    from regnet.io.serve_client import Client

    c = Client("http://127.0.0.1:8023")
    doc = c.detect(depth=depth_u16, intrinsics=(fx, fy, cx, cy), rgb=rgb)   # or points=..., colors=...
    for obj, grasps in doc["objects"].items():
        best = grasps[0]        # pose (4 x 4), position, quaternion_xyzw, width, score
"""

from __future__ import annotations

import io
import json
import urllib.error
import urllib.parse
import urllib.request

import numpy as np


class ServerError(RuntimeError):
    """A 4xx / 5xx answer: ``status`` and the server's one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(f"{status}: {message}")
        self.status, self.message = status, message


def encode_capture(**arrays) -> bytes:
    """The ``/detect`` request body: the non-None ``arrays`` in an ``.npz`` archive."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items() if v is not None})
    return buf.getvalue()


class Client:
    """``regnet-serve`` at ``url``; ``timeout`` seconds per request; ``token``: the server's ``--token``
    (sent as ``Authorization: Bearer``), if it has one."""

    def __init__(self, url: str = "http://127.0.0.1:8023", timeout: float = 120.0, token: str | None = None):
        self.url = url.rstrip("/")
        self.timeout = timeout
        self.token = token

    def _call(self, path: str, body: bytes | None = None, params: dict | None = None) -> dict:
        q = ("?" + urllib.parse.urlencode({k: str(v).lower() if isinstance(v, bool) else v
                                           for k, v in params.items()})) if params else ""
        headers = {"Content-Type": "application/octet-stream"} if body is not None else {}
        if self.token is not None:
            headers["Authorization"] = f"Bearer {self.token}"
        req = urllib.request.Request(self.url + path + q, data=body, method="POST" if body is not None else "GET",
                                     headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            try:
                msg = json.loads(e.read()).get("error", e.reason)
            except ValueError:
                msg = e.reason
            raise ServerError(e.code, msg) from None

    def health(self) -> dict:
        """``GET /health``: weights, precision, device, load and warm-up seconds."""
        return self._call("/health")

    def detect(self, depth=None, intrinsics=None, rgb=None, mask=None, segmentation=None, points=None, colors=None,
               camera_pose=None, extrinsics=None, **params) -> dict:
        """``POST /detect``: the ``regnet-infer --output`` JSON for one capture (arrays as
        :mod:`regnet.serve` describes; ``params``: ``score_threshold``, ``seed``, ``top_k``, ``nms``,
        ``no_table``, ``depth_scale``). Raises :class:`ServerError` for a refused request."""
        body = encode_capture(depth=depth, intrinsics=intrinsics, rgb=rgb, mask=mask, segmentation=segmentation,
                              points=points, colors=colors, camera_pose=camera_pose, extrinsics=extrinsics)
        return self._call("/detect", body, params)
