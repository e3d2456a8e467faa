"""A reader for KeyPose's TOD (transparent object dataset) stereo samples.

A sample folder (e.g. ``bottle_0/texture_5_pose_0/``) holds per frame ``NNNNNN_L.png`` and
``NNNNNN_R.png`` (rectified stereo), ``NNNNNN_mask.png`` (and ``_border.png``) for the left image,
and ``NNNNNN_L.pbtxt`` / ``NNNNNN_R.pbtxt``: KeyTargets text protos (KeyPose's ``data.proto``)
with ``kp_target { transform { element: x16 } camera { fx fy cx cy baseline resx resy }
keypoints { u v x y z visible } ... }`` and ``proj_targets``; ``data_params.pbtxt`` gives
``resx``, ``resy``, ``num_kp`` and the camera.

Per data.proto: the transform is ``cam_T_world`` (world to camera), row-major 4x4; keypoints carry
pixel ``u, v``, normalised ``x = u / resx``, ``y = v / resy``, and ``z`` the depth (m) of the
keypoint; the baseline is in metres.

:func:`parse_pbtxt` is a small protobuf text-format parser (no protobuf dependency): nested
messages (``{}`` or ``<>``), optional ``:``, repeated fields, ``[a, b]`` lists, numbers, strings,
enums/bools, ``#`` comments, ``,``/``;`` separators.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import is_int

__all__ = [
    "PbtxtError",
    "TODDataset",
    "parse_pbtxt",
    "read_key_targets",
    "read_pbtxt",
]


class PbtxtError(ValueError):
    """A malformed text proto; the message gives the source, line and column."""


#: Deepest nesting of messages :func:`parse_pbtxt` accepts (KeyPose's records use 3).
MAX_DEPTH = 64


_TOKEN = re.compile(
    r"""
    (?P<ws>\s+|\#[^\n]*)
  | (?P<str>"(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*')
  | (?P<num>[-+]?(?:(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?|0[xX][0-9a-fA-F]+)[fF]?(?![\w.]))
  | (?P<name>[-+]?[A-Za-z_][\w.]*(?:/[\w.]+)*)
  | (?P<sym>[{}<>\[\]:,;])
    """,
    re.VERBOSE,
)


def _tokens(text: str, source: str):
    pos, line, col0 = 0, 1, 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise PbtxtError(
                f"{source}:{line}:{pos - col0 + 1}: unexpected character {text[pos]!r}"
            )
        kind = m.lastgroup
        tok = m.group()
        if kind != "ws":
            yield kind, tok, line, pos - col0 + 1
        nl = tok.count("\n")
        if nl:
            line += nl
            col0 = m.start() + tok.rindex("\n") + 1
        pos = m.end()


def _scalar(kind: str, tok: str) -> Any:
    if kind == "str":
        body = tok[1:-1]
        return body.encode("latin-1", "backslashreplace").decode("unicode_escape")
    if kind == "num":
        t = tok.rstrip("fF") if not tok.lower().startswith(("0x", "-0x", "+0x")) else tok
        if re.fullmatch(r"[-+]?0[xX][0-9a-fA-F]+", t):
            return int(t, 16)
        if re.fullmatch(r"[-+]?\d+", t):
            return int(t)
        return float(t)
    low = tok.lower()
    if low in ("true", "t"):
        return True
    if low in ("false", "f"):
        return False
    if low.lstrip("+-") in ("inf", "infinity", "nan"):
        return float(low)
    return tok  # an enum value


def parse_pbtxt(text: str, *, source: str = "<string>") -> dict[str, list[Any]]:
    """Parse protobuf text format into ``{field: [values...]}`` (every field is a list).

    Nested messages become the same kind of dict. Numbers become int or float, ``true``/``false``
    bool, quoted strings str, other identifiers (enums) str.

    Raises:
        PbtxtError: (a ValueError) naming ``source``, the line and the column.
    """
    toks = list(_tokens(text, source))
    i = 0
    depth = 0

    def err(msg: str, at: int) -> PbtxtError:
        if at < len(toks):
            _, tok, line, col = toks[at]
            return PbtxtError(f"{source}:{line}:{col}: {msg}, got {tok!r}")
        return PbtxtError(f"{source}: {msg}, got end of input")

    def message(close: str | None) -> dict[str, list[Any]]:
        nonlocal i, depth
        if depth >= MAX_DEPTH:
            raise err(f"messages nested deeper than {MAX_DEPTH} levels", i - 1)
        depth += 1
        try:
            return _message(close)
        finally:
            depth -= 1

    def _message(close: str | None) -> dict[str, list[Any]]:
        nonlocal i
        out: dict[str, list[Any]] = {}
        while True:
            if i >= len(toks):
                if close is None:
                    return out
                raise err(f"expected {close!r}", i)
            kind, tok, _, _ = toks[i]
            if close is not None and kind == "sym" and tok == close:
                i += 1
                return out
            if kind != "name" or tok.startswith(("+", "-")):
                raise err("expected a field name", i)
            name = tok
            i += 1
            colon = i < len(toks) and toks[i][1] == ":"
            if colon:
                i += 1
            if i >= len(toks):
                raise err(f"expected a value for {name!r}", i)
            kind, tok, _, _ = toks[i]
            if kind == "sym" and tok in "{<":
                i += 1
                out.setdefault(name, []).append(message("}" if tok == "{" else ">"))
            elif kind == "sym" and tok == "[" and colon:
                i += 1
                vals = out.setdefault(name, [])
                while True:
                    if i >= len(toks):
                        raise err("expected ']'", i)
                    k2, t2, _, _ = toks[i]
                    if k2 == "sym" and t2 == "]":
                        i += 1
                        break
                    if k2 == "sym" and t2 in "{<":
                        i += 1
                        vals.append(message("}" if t2 == "{" else ">"))
                    elif k2 in ("num", "str", "name"):
                        vals.append(_scalar(k2, t2))
                        i += 1
                    else:
                        raise err("expected a list value", i)
                    if i < len(toks) and toks[i][1] == ",":
                        i += 1
            elif colon and kind in ("num", "str", "name"):
                val = _scalar(kind, tok)
                i += 1
                # adjacent string literals concatenate
                while kind == "str" and i < len(toks) and toks[i][0] == "str":
                    val += _scalar("str", toks[i][1])
                    i += 1
                out.setdefault(name, []).append(val)
            else:
                raise err(f"expected a value for {name!r}", i)
            if i < len(toks) and toks[i][0] == "sym" and toks[i][1] in ",;":
                i += 1

    return message(None)


def read_pbtxt(path: str | os.PathLike) -> dict[str, list[Any]]:
    """:func:`parse_pbtxt` of a file; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pbtxt file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise PbtxtError(f"{path}: not UTF-8 text ({e})") from e
    return parse_pbtxt(text, source=str(path))


def _one(msg: dict, key: str, source: str, default: Any = ...) -> Any:
    if not isinstance(msg, dict):
        raise ValueError(f"{source}: expected a message holding {key!r}, got {msg!r}")
    vals = msg.get(key)
    if not vals:
        if default is not ...:
            return default
        raise ValueError(f"{source}: missing field {key!r}")
    return vals[-1]  # text format: the last value of a singular field wins


def _message_field(msg: dict, key: str, source: str) -> dict:
    v = _one(msg, key, source)
    if not isinstance(v, dict):
        raise ValueError(f"{source}: field {key!r} must be a message {{...}}, got {v!r}")
    return v


def _number(v: Any, key: str, source: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{source}: field {key!r} must be a number, got {v!r}")
    return float(v)


def _count(v: Any, key: str, source: str) -> int:
    """An integer field (``resx``, ``num_kp``): an int, or a float with no fractional part."""
    x = _number(v, key, source)
    if not (np.isfinite(x) and x == int(x) and x >= 0):
        raise ValueError(f"{source}: field {key!r} must be a whole number >= 0, got {v!r}")
    return int(x)


def _camera(msg: dict, source: str) -> dict[str, float]:
    cam = _message_field(msg, "camera", source)
    out = {}
    for k in ("fx", "fy", "cx", "cy", "baseline", "resx", "resy"):
        v = _one(cam, k, source, None)
        if v is not None:
            out[k] = _number(v, f"camera.{k}", source)
    for k in ("fx", "fy", "cx", "cy"):
        if k not in out:
            raise ValueError(f"{source}: camera lacks {k!r}")
    for k in ("fx", "fy"):
        if not (np.isfinite(out[k]) and out[k] > 0):
            raise ValueError(f"{source}: camera.{k} must be a finite number > 0, got {out[k]}")
    for k in ("cx", "cy"):
        if not np.isfinite(out[k]):
            raise ValueError(f"{source}: camera.{k} must be finite, got {out[k]}")
    if "baseline" in out and not (np.isfinite(out["baseline"]) and out["baseline"] != 0):
        raise ValueError(
            f"{source}: camera.baseline must be finite and nonzero, got {out['baseline']}"
        )
    return out


def _target(msg: dict, source: str) -> dict[str, Any]:
    if not isinstance(msg, dict):
        raise ValueError(f"{source}: a target must be a message {{...}}, got {msg!r}")
    tr = _message_field(msg, "transform", source)
    el = np.asarray(
        [_number(v, "transform.element", source) for v in tr.get("element", [])], dtype=np.float64
    )
    if el.shape != (16,) or not np.all(np.isfinite(el)):
        raise ValueError(f"{source}: transform needs 16 elements (finite), got {el.size}")
    kps = msg.get("keypoints", [])
    uvz = np.array(
        [
            [_number(_one(k, c, source), f"keypoints.{c}", source) for c in ("u", "v", "z")]
            for k in kps
        ],
        dtype=np.float64,
    ).reshape(-1, 3)
    vis = np.array(
        [_number(_one(k, "visible", source, 1.0), "keypoints.visible", source) for k in kps],
        dtype=np.float64,
    )
    for name, values in (("keypoints (u, v, z)", uvz), ("keypoints.visible", vis)):
        if not np.all(np.isfinite(values)):
            i = int(np.flatnonzero(~np.all(np.isfinite(values.reshape(len(values), -1)), 1))[0])
            raise ValueError(f"{source}: {name} must be finite, keypoint {i} is {values[i]}")
    return {
        "transform": el.reshape(4, 4),
        "camera": _camera(msg, source),
        "keypoints": uvz,
        "visible": vis,
    }


def read_key_targets(path: str | os.PathLike) -> dict[str, Any]:
    """A KeyTargets record: ``kp_target`` and ``proj_targets`` as dicts.

    Each target: ``transform`` (4, 4) cam_T_world, ``camera`` {fx, fy, cx, cy, baseline, resx,
    resy}, ``keypoints`` (K, 3) (u, v, z), ``visible`` (K,). Also ``mirrored`` (bool).
    """
    source = str(path)
    msg = read_pbtxt(path)
    return {
        "kp_target": _target(_one(msg, "kp_target", source), source),
        "proj_targets": [_target(t, source) for t in msg.get("proj_targets", [])],
        "mirrored": bool(_one(msg, "mirrored", source, False)),
    }


def _read_image(path: Path, gray: bool = False) -> np.ndarray:
    from .bop import read_image

    return read_image(path, gray=gray)


class TODDataset:
    """Stereo frames of one or more TOD sample folders.

    Args:
        root: a sample folder (holding ``NNNNNN_L.png``) or any folder above such folders.

    Items are dicts: ``image_left``, ``image_right`` (H, W, 3) uint8 RGB, ``mask`` (H, W) bool
    (left image; ``border`` too when present), ``camera`` {fx, fy, cx, cy, baseline (m), resx,
    resy}, ``K`` (3, 3), ``baseline`` (m), ``keypoints_left`` / ``keypoints_right`` (K, 3)
    (u, v, z: pixels and depth in m), ``visible_left`` / ``visible_right`` (K,),
    ``keypoints_2d`` (K, 2) left (u, v), ``keypoints_cam`` (K, 3) left camera-frame points (m)
    back-projected from (u, v, z), ``transform_left`` / ``transform_right`` (4, 4) cam_T_world,
    ``proj_targets_left`` (the record's projection targets), ``folder``, ``frame``.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"TOD folder not found: {self.root}")
        lefts = sorted(self.root.rglob("*_L.png"))
        self._frames = [(p.parent, p.name[: -len("_L.png")]) for p in lefts]
        if not self._frames:
            raise FileNotFoundError(f"{self.root}: no TOD frames (*_L.png) found")

    def __len__(self) -> int:
        return len(self._frames)

    def data_params(self, folder: Path | None = None) -> dict[str, Any]:
        """``data_params.pbtxt`` of a sample folder (the first one by default)."""
        folder = self._frames[0][0] if folder is None else Path(folder)
        path = folder / "data_params.pbtxt"
        msg = read_pbtxt(path)
        out: dict[str, Any] = {
            k: _count(_one(msg, k, str(path)), k, str(path))
            for k in ("resx", "resy", "num_kp")
            if k in msg
        }
        if "camera" in msg:
            out["camera"] = _camera(msg, str(path))
        return out

    def __getitem__(self, i: int) -> dict:
        if not is_int(i):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        folder, frame = self._frames[int(i)]
        left = read_key_targets(folder / f"{frame}_L.pbtxt")
        right = read_key_targets(folder / f"{frame}_R.pbtxt")
        cam = left["kp_target"]["camera"]
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
        kl = left["kp_target"]["keypoints"]
        xyz = np.stack(
            [
                (kl[:, 0] - cam["cx"]) * kl[:, 2] / cam["fx"],
                (kl[:, 1] - cam["cy"]) * kl[:, 2] / cam["fy"],
                kl[:, 2],
            ],
            axis=1,
        )
        kr = right["kp_target"]["keypoints"]
        if len(kr) != len(kl):
            raise ValueError(
                f"{folder / (frame + '_R.pbtxt')}: {len(kr)} keypoints, but "
                f"{frame}_L.pbtxt has {len(kl)}"
            )
        image_left = _read_image(folder / f"{frame}_L.png")
        image_right = _read_image(folder / f"{frame}_R.png")
        if image_right.shape != image_left.shape:
            raise ValueError(
                f"{folder / (frame + '_R.png')}: image is {image_right.shape[:2]}, the left "
                f"image {image_left.shape[:2]}"
            )
        for side, record in (("L", left), ("R", right)):
            self._check_size(folder, frame, side, image_left.shape, record["kp_target"]["camera"])
        item = {
            "image_left": image_left,
            "image_right": image_right,
            "camera": dict(cam),
            "K": K,
            "baseline": cam.get("baseline", float("nan")),
            "keypoints_left": kl,
            "keypoints_right": right["kp_target"]["keypoints"],
            "visible_left": left["kp_target"]["visible"],
            "visible_right": right["kp_target"]["visible"],
            "keypoints_2d": kl[:, :2].copy(),
            "keypoints_cam": xyz,
            "transform_left": left["kp_target"]["transform"],
            "transform_right": right["kp_target"]["transform"],
            "proj_targets_left": left["proj_targets"],
            "folder": folder,
            "frame": frame,
        }
        for key in ("mask", "border"):
            p = folder / f"{frame}_{key}.png"
            if p.is_file():
                m = _read_image(p, gray=True)
                if m.shape != image_left.shape[:2]:
                    raise ValueError(
                        f"{p}: {key} is {m.shape}, the left image {image_left.shape[:2]}"
                    )
                item[key] = m > 0
        return item

    def _check_size(self, folder: Path, frame: str, side: str, shape, cam: dict) -> None:
        """The image agrees with its record's camera (``resx``, ``resy``, a principal point
        inside it) and with the folder's ``data_params.pbtxt`` (``resx``, ``resy``)."""
        h, w = int(shape[0]), int(shape[1])
        image = folder / f"{frame}_{side}.png"
        sizes = [(f"{frame}_{side}.pbtxt camera", cam.get("resx"), cam.get("resy"))]
        params = folder / "data_params.pbtxt"
        if params.is_file():
            dp = self.data_params(folder)
            sizes.append(("data_params.pbtxt", dp.get("resx"), dp.get("resy")))
            if "camera" in dp:
                c = dp["camera"]
                sizes.append(("data_params.pbtxt camera", c.get("resx"), c.get("resy")))
        for where, rx, ry in sizes:
            if rx is not None and ry is not None and (float(rx), float(ry)) != (w, h):
                raise ValueError(
                    f"{image}: image is {w}x{h}, {where} says {rx:g}x{ry:g} (resized or cropped?)"
                )
        if not (0 <= cam["cx"] <= w and 0 <= cam["cy"] <= h):
            raise ValueError(
                f"{image}: image is {w}x{h}, but {frame}_{side}.pbtxt's principal point "
                f"({cam['cx']:g}, {cam['cy']:g}) lies outside it"
            )

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"TODDataset({str(self.root)!r}, {len(self)} frames)"
