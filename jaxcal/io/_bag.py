"""ROS 1 (``.bag``) and ROS 2 (``.db3`` / ``.mcap``) recordings: TF chains, pose topics, CameraInfo.

Built on the pure-Python ``rosbags`` package (no ROS install), an optional dependency
(``pip install jaxcal[ros]``) imported only when a bag is read. Lengths are metres, as ROS defines
them (REP 103); stamps are seconds (float64, the bag's own clock); poses are ``T_parent_child``
(docs/conventions.md: frame ``child`` seen from ``parent``), quaternions in ROS order ``(x, y, z,
w)`` on disk and ``(w, x, y, z)`` inside jaxcal.

A bag cut short (a recorder killed: a ROS 1 ``.bag.active`` without index, an ``.mcap`` without
its footer, a copy that stopped half way) is read record by record up to the first incomplete one;
a :class:`BagTruncatedWarning` says why and what was read. A ROS 2 directory without its
``metadata.yaml`` is read from its storage files; a cut ``.db3`` cannot be opened by sqlite at all
and gives a ``ValueError``.
"""

from __future__ import annotations

import bz2
import dataclasses
import struct
import warnings
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..lie import _so3 as so3
from ._align import interpolate_poses
from ._posefile import PoseSeries

__all__ = ["read_bag", "bag_info", "BagInfo", "CameraInfo", "BagTruncatedWarning"]

_INSTALL_HINT = "pip install jaxcal[ros]"
_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_POSE_TYPES = {
    "geometry_msgs/msg/PoseStamped": "PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped": "TransformStamped",
    "nav_msgs/msg/Odometry": "Odometry",
}
_TF_TYPE = "tf2_msgs/msg/TFMessage"
_TF_TYPES = (_TF_TYPE, "tf/msg/tfMessage")  # the second: old ROS 1 bags, same layout
_CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
_QUAT_TOL = 1e-3  # |q| - 1 beyond this is a corrupt quaternion, not float rounding


class BagTruncatedWarning(UserWarning):
    """The bag ended early (or lost its index); what could be read was read."""


def _rosbags() -> dict[str, Any]:
    """Import ``rosbags`` lazily, with an install hint when it is missing."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
        from rosbags.typesys.msg import normalize_msgtype
    except ImportError:
        raise ImportError(
            "reading ROS bags needs the optional 'rosbags' package: "
            + _INSTALL_HINT
            + " (or pip install rosbags)"
        ) from None
    return dict(
        AnyReader=AnyReader,
        Stores=Stores,
        get_typestore=get_typestore,
        get_types_from_msg=get_types_from_msg,
        get_types_from_idl=get_types_from_idl,
        normalize_msgtype=normalize_msgtype,
    )


# --------------------------------------------------------------------------------------------
# Loading: the rosbags readers, or a record-by-record scan of a damaged ROS 1 / MCAP file.


@dataclasses.dataclass
class _Raw:
    """What a pass over a bag gave: types and record stamps of every topic, messages of some."""

    path: str
    format: str
    types: dict[str, str] = dataclasses.field(default_factory=dict)
    stamps: dict[str, list[int]] = dataclasses.field(default_factory=lambda: defaultdict(list))
    msgs: dict[str, list[tuple[int, Any]]] = dataclasses.field(
        default_factory=lambda: defaultdict(list)
    )
    problem: str | None = None  # why reading stopped early


def _default_store(rb, ros1: bool):
    """The type store for bags without embedded definitions (ROS 1 Noetic lacks tf2_msgs)."""
    store = rb["get_typestore"](rb["Stores"].ROS1_NOETIC if ros1 else rb["Stores"].ROS2_HUMBLE)
    if _TF_TYPE not in store.fielddefs:
        tf_msg = "geometry_msgs/TransformStamped[] transforms"  # tf2_msgs/msg/TFMessage.msg
        store.register(rb["get_types_from_msg"](tf_msg, _TF_TYPE))
    return store


def _read_with_rosbags(rb, bag_path: Path, raw: _Raw, want, all_stamps: bool, ros1: bool) -> None:
    with rb["AnyReader"]([bag_path], default_typestore=_default_store(rb, ros1)) as reader:
        for c in reader.connections:
            raw.types[c.topic] = c.msgtype
        wanted = [c for c in reader.connections if want(c.topic, c.msgtype)]
        if not wanted and not all_stamps:
            return
        try:
            for conn, t, data in reader.messages(connections=() if all_stamps else wanted):
                raw.stamps[conn.topic].append(t)
                if want(conn.topic, conn.msgtype):
                    raw.msgs[conn.topic].append((t, reader.deserialize(data, conn.msgtype)))
        except Exception as err:  # a damaged chunk half way: keep what came before it
            _note(raw, f"reading stopped at a damaged record ({err})")


def _note(raw: _Raw, problem: str) -> None:
    raw.problem = problem if raw.problem is None else f"{raw.problem}; {problem}"


class _Cut(Exception):
    """A record runs past the end of the data; ``partial``: what of it is there, if anything."""

    def __init__(self, partial=None):
        super().__init__()
        self.partial = partial


def _u32(buf: bytes, pos: int) -> int:
    if pos + 4 > len(buf):
        raise _Cut
    return struct.unpack_from("<I", buf, pos)[0]


def _ros1_fields(block: bytes) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos + 4 <= len(block):
        n = _u32(block, pos)
        name, _, value = block[pos + 4 : pos + 4 + n].partition(b"=")
        fields[name.decode()] = value
        pos += 4 + n
    return fields


def _ros1_records(buf: bytes, pos: int):
    """Yield ``(fields, data)`` of each complete ROS 1 record; raise :class:`_Cut` on a partial one,
    with the partial record's fields and data attached."""
    while pos < len(buf):
        hlen = _u32(buf, pos)
        if pos + 4 + hlen > len(buf):
            raise _Cut
        fields = _ros1_fields(buf[pos + 4 : pos + 4 + hlen])
        pos += 4 + hlen
        dlen = _u32(buf, pos)
        data = buf[pos + 4 : pos + 4 + dlen]
        pos += 4 + dlen
        if len(data) < dlen:
            raise _Cut((fields, data))
        yield fields, data


def _decompress_partial(method: str, data: bytes) -> bytes:
    if method == "none":
        return data
    if method == "bz2":
        return bz2.BZ2Decompressor().decompress(data)
    if method == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise ValueError(f"unknown ROS 1 chunk compression {method!r}")


def _scan_ros1(buf: bytes, raw: _Raw, want, normalize) -> tuple[dict, dict]:
    """Walk the records of a ROS 1 bag (chunks in order); return its connections and messages."""
    conns: dict[int, tuple[str, str, str]] = {}
    payloads: dict[str, list[tuple[int, bytes]]] = defaultdict(list)

    def inner(records):
        for fields, data in records:
            op = fields.get("op", b"\x00")[0]
            if op == 0x07:  # connection
                c = _ros1_fields(data)
                conns[_u32(fields["conn"], 0)] = (
                    fields["topic"].decode(),
                    normalize(c["type"].decode()),
                    c.get("message_definition", b"").decode(),
                )
            elif op == 0x02:  # message data
                cid = _u32(fields["conn"], 0)
                if cid not in conns:
                    continue
                sec, nsec = struct.unpack("<II", fields["time"])
                topic, msgtype, _ = conns[cid]
                t = sec * 1_000_000_000 + nsec
                raw.stamps[topic].append(t)
                if want(topic, raw.types.setdefault(topic, msgtype)):
                    payloads[topic].append((t, data))

    try:
        for fields, data in _ros1_records(buf, len(_ROS1_MAGIC)):
            op = fields.get("op", b"\x00")[0]
            index_pos = struct.unpack("<Q", fields["index_pos"])[0] if op == 0x03 else 1
            if index_pos == 0:
                _note(raw, "the bag is not indexed (its recorder did not close it)")
            elif index_pos >= len(buf):
                _note(raw, "the bag's index is missing (the file was cut short)")
            if op == 0x05:  # chunk
                method = fields["compression"].decode()
                inner(_ros1_records(_decompress_partial(method, data), 0))
            elif op == 0x07:  # connection records of the index section
                inner([(fields, data)])
    except _Cut as cut:
        fields, data = cut.partial or ({}, b"")
        if fields.get("op", b"\x00")[0] == 0x05:
            try:
                inner(_ros1_records(_decompress_partial(fields["compression"].decode(), data), 0))
            except (_Cut, OSError, EOFError, RuntimeError):
                pass
        _note(raw, "the file ends inside a record (truncated)")
    return {c[0]: c for c in conns.values()}, payloads


def _mcap_str(buf: bytes, pos: int) -> tuple[str, int]:
    n = _u32(buf, pos)
    return buf[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def _mcap_records(buf: bytes, pos: int):
    while pos < len(buf):
        if pos + 9 > len(buf):
            raise _Cut
        op = buf[pos]
        (n,) = struct.unpack_from("<Q", buf, pos + 1)
        body = buf[pos + 9 : pos + 9 + n]
        pos += 9 + n
        if len(body) < n:
            raise _Cut((op, body))
        yield op, body


def _scan_mcap(buf: bytes, raw: _Raw, want, normalize=None) -> tuple[dict, dict]:
    """Walk the records of an MCAP file; return ``{topic: (topic, type, schema, encoding)}`` and
    the raw messages."""
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[str, int]] = {}
    payloads: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    ended = False

    def inner(records):
        nonlocal ended
        for op, body in records:
            if op == 0x03:  # schema: id, name, encoding, data
                (sid,) = struct.unpack_from("<H", body, 0)
                name, p = _mcap_str(body, 2)
                enc, p = _mcap_str(body, p)
                schemas[sid] = (name, enc, body[p + 4 : p + 4 + _u32(body, p)].decode())
            elif op == 0x04:  # channel: id, schema id, topic, ...
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _mcap_str(body, 4)
                channels[cid] = (topic, sid)
                raw.types.setdefault(topic, schemas.get(sid, ("",))[0])
            elif op == 0x05:  # message: channel, sequence, log time, publish time, data
                cid, _, t = struct.unpack_from("<HIQ", body, 0)
                if cid not in channels:
                    continue
                topic = channels[cid][0]
                raw.stamps[topic].append(t)
                if want(topic, raw.types[topic]):
                    payloads[topic].append((t, body[22:]))
            elif op == 0x06:  # chunk: start, end, size, crc, compression, records
                comp, p = _mcap_str(body, 28)
                data = body[p + 8 :]
                inner(_mcap_records(_mcap_decompress(comp, data), 0))
            elif op == 0x02:  # footer
                ended = True
                return

    try:
        inner(_mcap_records(buf, len(_MCAP_MAGIC)))
    except _Cut as cut:
        op, body = cut.partial or (0, b"")
        if op == 0x06:
            try:
                comp, p = _mcap_str(body, 28)
                inner(_mcap_records(_mcap_decompress(comp, body[p + 8 :]), 0))
            except Exception:  # a compressed chunk cut in half: nothing more to recover
                pass
    if not ended:
        _note(raw, "the file ends before the MCAP footer (truncated)")
    kept = {}
    for topic, sid in channels.values():
        name, enc, text = schemas.get(sid, (raw.types.get(topic, ""), "", ""))
        kept[topic] = (topic, name, text if enc in ("ros2msg", "ros2idl") else "", enc)
    return kept, payloads


def _scan_sqlite(path: Path, raw: _Raw, want) -> tuple[dict, dict]:
    """Rows of a ROS 2 ``.db3`` read with sqlite3 directly (a recording whose metadata.yaml was
    never written: the recorder was killed); stops at the first unreadable page."""
    import sqlite3

    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        rows = con.execute("SELECT id, name, type FROM topics")
        topics = {i: (name, typ) for i, name, typ in rows}
    except sqlite3.DatabaseError as err:
        raise ValueError(
            f"{raw.path}: cannot read the ROS 2 sqlite3 bag {path.name}: {err}"
        ) from None
    try:
        defs = {
            typ: (enc, text)
            for typ, enc, text in con.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            )
        }
    except sqlite3.DatabaseError:  # before Iron: no definitions stored, the default store serves
        defs = {}
    conns, payloads = {}, defaultdict(list)
    for name, typ in topics.values():
        raw.types[name] = typ
        enc, text = defs.get(typ, ("", ""))
        conns[name] = (name, typ, text, enc)
    try:
        rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        for tid, t, data in rows:
            name, typ = topics.get(tid, ("", ""))
            raw.stamps[name].append(t)
            if want(name, typ):
                payloads[name].append((t, bytes(data)))
    except sqlite3.DatabaseError as err:
        _note(raw, f"reading stopped at a damaged page ({err})")
    finally:
        con.close()
    return conns, payloads


def _mcap_decompress(comp: str, data: bytes) -> bytes:
    if comp == "":
        return data
    if comp == "zstd":
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        return zstd.ZstdDecompressor().decompress(data)
    if comp == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    raise ValueError(f"unknown MCAP chunk compression {comp!r}")


def _deserialize_scanned(rb, raw: _Raw, conns: dict, payloads: dict, ros1: bool) -> None:
    """Deserialize scanned messages with the bag's own definitions over the default type store."""
    store = _default_store(rb, ros1)
    typs: dict = {}
    for topic in payloads:
        _, msgtype, text, *enc = conns[topic]
        name = rb["normalize_msgtype"](msgtype)
        raw.types[topic] = name
        if name in store.fielddefs or not text:
            continue
        if enc and enc[0] == "ros2idl":
            for part in text.split("=" * 80 + "\n"):
                if part.startswith("IDL: "):
                    part = part.split("\n", 1)[1]
                if part.strip():
                    typs.update(rb["get_types_from_idl"](part))
        else:
            typs.update(rb["get_types_from_msg"](text, name))
    store.register({k: v for k, v in typs.items() if k not in store.fielddefs})
    fn = store.deserialize_ros1 if ros1 else store.deserialize_cdr
    for topic, items in payloads.items():
        name = raw.types[topic]
        for t, data in items:
            try:
                raw.msgs[topic].append((t, fn(data, name)))
            except Exception as err:
                _note(raw, f"a message on {topic} could not be decoded ({err})")
                break


def _load(
    path, want: Callable[[str, str], bool], all_stamps: bool = False, stacklevel: int = 5
) -> _Raw:
    """One pass over the bag at ``path``: the types of all topics, the record stamps (all topics
    when ``all_stamps``), and the deserialized messages of the topics ``want(topic, type)``
    picks."""
    rb = _rosbags()
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such bag file or directory")
    storage = p
    if p.is_dir():
        files = sorted(p.glob("*.mcap")) + sorted(p.glob("*.db3"))
        if not files:
            raise ValueError(f"{path}: a directory, but no ROS 2 storage file (.mcap, .db3) in it")
        storage = files[0]
    with open(storage, "rb") as fh:
        head = fh.read(16)
    ros1 = head.startswith(_ROS1_MAGIC)
    if not (ros1 or head.startswith(_MCAP_MAGIC) or head.startswith(_SQLITE_MAGIC)):
        raise ValueError(f"{path}: not a ROS bag (neither ROS 1 .bag nor ROS 2 .mcap/.db3)")
    fmt = (
        "ROS 1 bag" if ros1 else ("ROS 2 mcap" if head.startswith(_MCAP_MAGIC) else "ROS 2 sqlite3")
    )
    raw = _Raw(str(path), fmt)
    bag_dir = storage.parent if (storage.parent / "metadata.yaml").exists() and not ros1 else None
    reason = None
    if ros1 and storage.suffix == ".bag" or bag_dir is not None:
        try:
            _read_with_rosbags(rb, storage if ros1 else bag_dir, raw, want, all_stamps, ros1)
        except Exception as err:  # no index, damaged index, no footer: scan the records instead
            reason = str(err)
            raw = _Raw(str(path), fmt)
        else:
            _warn_problem(raw, stacklevel)
            return raw
    if ros1 or not p.is_dir():
        files = [storage]
    else:  # a ROS 2 recording without metadata.yaml: every storage file of its kind, in name order
        files = [f for f in files if f.suffix == storage.suffix]
    conns, payloads = {}, defaultdict(list)
    for f in files:
        if fmt == "ROS 2 sqlite3":
            c, pl = _scan_sqlite(f, raw, want)
        else:
            scan = _scan_ros1 if ros1 else _scan_mcap
            c, pl = scan(f.read_bytes(), raw, want, rb["normalize_msgtype"])
        conns.update(c)
        for topic, items in pl.items():
            payloads[topic].extend(items)
    _deserialize_scanned(rb, raw, conns, payloads, ros1)
    if reason is not None and raw.problem is None:
        _note(raw, f"{reason.rstrip('.')}; read it record by record")
    _warn_problem(raw, stacklevel)
    return raw


def _warn_problem(raw: _Raw, stacklevel: int) -> None:
    if raw.problem is None:
        return
    n = sum(len(v) for v in raw.stamps.values())
    ts = [t for v in raw.stamps.values() for t in v]
    span = f" from t = {min(ts) * 1e-9:.3f} s to {max(ts) * 1e-9:.3f} s" if ts else ""
    warnings.warn(
        f"{raw.path}: {raw.problem}; read {n} messages{span}, the rest is lost",
        BagTruncatedWarning,
        stacklevel=stacklevel,
    )


# --------------------------------------------------------------------------------------------
# Messages to arrays.


def _frame(name: str) -> str:
    return name.lstrip("/")  # ROS 1 tf allowed "/base_link"; tf2 names have no leading slash


def _quat_xyz(rot, pos) -> tuple[list[float], list[float]]:
    return [rot.w, rot.x, rot.y, rot.z], [pos.x, pos.y, pos.z]


def _poses(q: list, p: list, what: str) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(np.abs(n - 1.0) <= _QUAT_TOL))
    if bad.size:
        raise ValueError(f"{what}: quaternion {bad[0]} is not unit (norm {n[bad[0]]:.6f})")
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = _rotations(q / n[:, None])
    T[:, :3, 3] = np.asarray(p, dtype=float).reshape(-1, 3)
    return T


_to_matrix = jax.jit(so3.to_matrix)


def _rotations(q: np.ndarray) -> np.ndarray:
    """``(n, 3, 3)`` from unit ``(n, 4)`` quaternions, padded to a power of two so that bags of any
    length share a few compiled shapes."""
    size = max(8, 1 << (len(q) - 1).bit_length())
    padded = np.zeros((size, 4))
    padded[:, 0] = 1.0
    padded[: len(q)] = q
    return np.asarray(_to_matrix(padded))[: len(q)]


def _inverse(T: np.ndarray) -> np.ndarray:
    R, p = np.swapaxes(T[..., :3, :3], -1, -2), T[..., :3, 3]
    out = np.zeros_like(T)
    out[..., :3, :3], out[..., :3, 3], out[..., 3, 3] = R, -np.einsum("...ij,...j->...i", R, p), 1.0
    return out


def _stamp_of(header, t_record: int, stamp: str) -> int:
    """Nanoseconds (integers keep the bag's resolution; seconds since 1970 as float64 would round
    to 0.24 us before any interpolation)."""
    if stamp == "record":
        return t_record
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def _increasing(t: np.ndarray, T: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Sort by stamp; of repeated stamps keep the last message."""
    if np.all(t == 0.0):
        raise ValueError(
            f"{what}: every header stamp is zero; pass stamp='record' to use the "
            "times the bag recorded the messages at"
        )
    order = np.argsort(t, kind="stable")
    t, T = t[order], T[order]
    keep = np.append(np.diff(t) > 0, True)
    return t[keep], T[keep]


@dataclasses.dataclass
class _Link:
    parent: str
    child: str
    static: bool
    topic: str
    t: np.ndarray  # (n,) int64 ns
    T: np.ndarray  # (n, 4, 4) T_parent_child


def _tf_links(raw: _Raw, tf_topics, stamp: str) -> dict[tuple[str, str], _Link]:
    acc: dict[tuple[str, str], dict] = {}
    for topic in tf_topics:
        static = topic.rstrip("/").endswith("tf_static")
        for t_rec, msg in raw.msgs.get(topic, []):
            for tr in msg.transforms:
                key = (_frame(tr.header.frame_id), _frame(tr.child_frame_id))
                a = acc.setdefault(key, dict(static=static, topic=topic, t=[], q=[], p=[]))
                if a["static"] and not static:  # published on /tf too: it moves
                    a.update(static=False, topic=topic, t=[], q=[], p=[])
                elif static and not a["static"]:
                    continue
                q, p = _quat_xyz(tr.transform.rotation, tr.transform.translation)
                a["t"].append(_stamp_of(tr.header, t_rec, stamp))
                a["q"].append(q)
                a["p"].append(p)
    links = {}
    for (parent, child), a in acc.items():
        what = f"TF {parent}->{child} on {a['topic']}"
        T = _poses(a["q"], a["p"], what)
        t = np.asarray(a["t"], dtype=np.int64)
        if a["static"]:  # latched and republished: the last one holds, whatever its stamp
            t, T = t[-1:], T[-1:]
        else:
            t, T = _increasing(t, T, what)
        links[(parent, child)] = _Link(parent, child, a["static"], a["topic"], t, T)
    return links


def _tf_chain(links: dict, parent: str, child: str, where: str) -> tuple[list, list]:
    """Links from the common ancestor down to ``parent`` and down to ``child`` (top first)."""
    parents: dict[str, list[_Link]] = defaultdict(list)
    for link in links.values():
        parents[link.child].append(link)
    frames = sorted({f for k in links for f in k})
    for name in (parent, child):
        if name not in frames:
            shown = ", ".join(frames) if frames else "none (no /tf or /tf_static messages)"
            raise ValueError(f"{where}: no TF frame {name!r} in the bag; its frames: {shown}")
    up: dict[str, _Link] = {f: ks[0] for f, ks in parents.items()}

    def ancestry(f):
        out = [f]
        while out[-1] in up:
            if len(parents[out[-1]]) > 1:
                names = " and ".join(repr(k.parent) for k in parents[out[-1]])
                raise ValueError(
                    f"{where}: TF frame {out[-1]!r} has two parents, {names}; a TF "
                    "tree gives each frame one parent"
                )
            out.append(up[out[-1]].parent)
            if len(out) > len(frames) + 1:
                raise ValueError(f"{where}: the TF frames around {f!r} form a loop")
        return out

    a_p, a_c = ancestry(parent), ancestry(child)
    common = next((f for f in a_c if f in set(a_p)), None)
    if common is None:
        raise ValueError(
            f"{where}: TF frames {parent!r} (tree root {a_p[-1]!r}) and {child!r} "
            f"(tree root {a_c[-1]!r}) are not connected"
        )
    down_p = [up[f] for f in a_p[: a_p.index(common)]][::-1]
    down_c = [up[f] for f in a_c[: a_c.index(common)]][::-1]
    return down_p, down_c


def _link_at(link: _Link, t: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """The link's poses at ``t``: its own sample where it has one at that very stamp (the usual case
    of a robot_state_publisher, which stamps all joints alike), else interpolated."""
    idx = np.minimum(np.searchsorted(link.t, t), len(link.t) - 1)
    exact = link.t[idx] == t
    T = link.T[idx].copy()
    valid = exact.copy()
    if not exact.all():
        ref = link.t[0]  # interpolate in seconds relative to the link's first update
        series = PoseSeries(link.T, (link.t - ref) / 1e9, "m")
        Ti, vi = interpolate_poses(series, (t[~exact] - ref) / 1e9, max_gap=max_gap)
        T[~exact], valid[~exact] = Ti, vi
    return T, valid


def _compose_chain(links: dict, parent: str, child: str, where: str, max_gap: float):
    down_p, down_c = _tf_chain(links, parent, child, where)
    chain = down_p + down_c
    dynamic = [k for k in down_c[::-1] + down_p[::-1] if not k.static]
    if not dynamic:  # all static: one pose
        t = np.array([max(k.t[0] for k in chain)] if chain else [0], dtype=np.int64)
        drive = None
    else:
        drive = dynamic[0]  # the moving link nearest the child: its updates are the stamps
        t = drive.t
    keep = np.ones(len(t), bool)
    at: dict[int, np.ndarray] = {}
    for link in chain:
        if link.static or link is drive:
            at[id(link)] = np.broadcast_to(link.T, (len(t), 4, 4))
            continue
        if len(link.t) < 3:
            raise ValueError(
                f"{where}: TF {link.parent}->{link.child} has only {len(link.t)} "
                "updates in the bag, too few to interpolate (publish a fixed link on "
                "/tf_static)"
            )
        T, valid = _link_at(link, t, max_gap)
        at[id(link)] = T
        if not valid.all():
            warnings.warn(
                f"{where}: {int((~valid).sum())} of {len(t)} stamps of {parent}->{child} dropped: "
                f"TF {link.parent}->{link.child} is known only from {link.t[0] / 1e9:.3f} to "
                f"{link.t[-1] / 1e9:.3f} s"
                + (f" (or with gaps over {max_gap} s)" if np.isfinite(max_gap) else "")
                + " and is not extrapolated",
                stacklevel=5,
            )
        keep &= valid
    if not keep.any():
        raise ValueError(
            f"{where}: no stamp of {parent}->{child} falls inside the time range of "
            "every link of its TF chain"
        )

    def product(links_down):
        T = np.tile(np.eye(4), (int(keep.sum()), 1, 1))
        for link in links_down:
            T = T @ at[id(link)][keep]
        return T

    T_common_parent, T_common_child = product(down_p), product(down_c)
    return t[keep], _inverse(T_common_parent) @ T_common_child


def _topic_series(raw: _Raw, topic: str, stamp: str) -> tuple[np.ndarray, np.ndarray, str]:
    kind = _POSE_TYPES[raw.types[topic]]
    t, q, p, frames = [], [], [], set()
    for t_rec, msg in raw.msgs.get(topic, []):
        if kind == "TransformStamped":
            pair = _quat_xyz(msg.transform.rotation, msg.transform.translation)
            frames.add((msg.header.frame_id, msg.child_frame_id))
        else:
            pose = msg.pose if kind == "PoseStamped" else msg.pose.pose
            pair = _quat_xyz(pose.orientation, pose.position)
            frames.add((msg.header.frame_id, getattr(msg, "child_frame_id", "")))
        t.append(_stamp_of(msg.header, t_rec, stamp))
        q.append(pair[0])
        p.append(pair[1])
    if not t:
        raise ValueError(f"{raw.path}: topic {topic} has no messages that could be read")
    what = f"{raw.path}: {topic}"
    t, T = _increasing(np.asarray(t, dtype=np.int64), _poses(q, p, what), what)
    (frame, child), *more = sorted(frames)
    label = f"{_frame(frame)}->{_frame(child)}" if child else _frame(frame)
    if more:
        label += " (frames vary)"
    return t, T, label


@dataclasses.dataclass(frozen=True)
class CameraInfo:
    """Camera intrinsics from a ``sensor_msgs/CameraInfo`` topic.

    Attributes:
        K: ``(3, 3)`` camera matrix (pixels).
        P: ``(3, 4)`` projection matrix of the rectified image.
        distortion: ``(n,)`` distortion coefficients in ``distortion_model``'s order (``plumb_bob``:
            ``k1, k2, p1, p2, k3``, OpenCV's order).
        distortion_model: e.g. ``"plumb_bob"``, ``"rational_polynomial"``, ``"equidistant"``.
        width, height: image size (pixels). frame_id: the camera's optical frame.
        t: ``(N,)`` header stamps (s) of the messages; ``K`` etc. are the last message's.
    """

    K: np.ndarray
    distortion: np.ndarray
    distortion_model: str
    width: int
    height: int
    frame_id: str
    P: np.ndarray
    t: np.ndarray


def _camera_info(raw: _Raw, topic: str, stamp: str) -> CameraInfo:
    items = raw.msgs.get(topic, [])
    if not items:
        raise ValueError(f"{raw.path}: topic {topic} has no messages that could be read")

    def field(msg, name):  # ROS 1 names K, D, P; ROS 2 names k, d, p
        return np.asarray(
            getattr(msg, name.lower(), None) if hasattr(msg, name.lower()) else getattr(msg, name),
            dtype=float,
        )

    t_rec, last = items[-1]
    K = field(last, "K").reshape(3, 3)
    changed = any(not np.array_equal(field(m, "K").reshape(3, 3), K) for _, m in items[:-1])
    if changed:
        warnings.warn(
            f"{raw.path}: {topic}: K changes during the bag; returning the last message's",
            stacklevel=5,
        )
    t = np.asarray([_stamp_of(m.header, tr, stamp) for tr, m in items]) / 1e9
    return CameraInfo(
        K,
        field(last, "D"),
        str(last.distortion_model),
        int(last.width),
        int(last.height),
        _frame(last.header.frame_id),
        field(last, "P").reshape(3, 4),
        t,
    )


# --------------------------------------------------------------------------------------------
# Public functions.


def _topics_listing(raw: _Raw) -> str:
    if not raw.types:
        return "none"
    return ", ".join(f"{k} ({v})" for k, v in sorted(raw.types.items()))


def _check_topic(raw: _Raw, topic: str, allowed: tuple[str, ...], kind: str) -> None:
    if topic not in raw.types:
        raise ValueError(f"{raw.path}: no topic {topic!r}; its topics: {_topics_listing(raw)}")
    if raw.types[topic] not in allowed:
        names = ", ".join(a.replace("/msg/", "/") for a in allowed)
        hint = "; for TF use frames=(parent, child)" if raw.types[topic] in _TF_TYPES else ""
        raise ValueError(
            f"{raw.path}: topic {topic} is {raw.types[topic]}, not a {kind} ({names}){hint}"
        )


def _parse_frames(frames) -> tuple[str, str]:
    if isinstance(frames, str):
        parts = frames.split(":")
        if len(parts) != 2 or not all(parts):
            raise ValueError(f"frames: expected 'parent:child', got {frames!r}")
        return _frame(parts[0]), _frame(parts[1])
    try:
        parent, child = frames
    except (TypeError, ValueError):
        raise TypeError(
            f"frames: expected (parent, child) or 'parent:child', got {frames!r}"
        ) from None
    if not (isinstance(parent, str) and isinstance(child, str) and parent and child):
        raise TypeError(f"frames: expected two frame names, got {frames!r}")
    return _frame(parent), _frame(child)


class _Request:
    """What to pull out of a bag, so that one pass serves several series (the CLI's robot and
    sensor streams)."""

    def __init__(self, frames=None, topic=None, camera_info=None, tf_topics=("/tf", "/tf_static")):
        given = [x is not None for x in (frames, topic, camera_info)]
        if sum(given) != 1:
            raise ValueError(
                "read_bag: give exactly one of frames=(parent, child), topic=... or camera_info=..."
            )
        self.frames = None if frames is None else _parse_frames(frames)
        self.topic = topic
        self.camera_info = camera_info
        self.tf_topics = tuple(tf_topics)

    def wants(self, topic: str, msgtype: str) -> bool:
        if self.frames is not None:
            return topic in self.tf_topics and msgtype in _TF_TYPES
        return topic == (self.topic if self.topic is not None else self.camera_info)

    def extract(self, raw: _Raw, stamp: str, max_gap: float):
        if self.frames is not None:
            present = [k for k in self.tf_topics if k in raw.types]
            if not present:
                raise ValueError(
                    f"{raw.path}: no TF topic ({', '.join(self.tf_topics)}) in the "
                    f"bag; its topics: {_topics_listing(raw)}"
                )
            links = _tf_links(raw, present, stamp)
            parent, child = self.frames
            t, T = _compose_chain(links, parent, child, raw.path, max_gap)
            return PoseSeries(T, t / 1e9, "m", f"{raw.path}: TF {parent}->{child}")
        if self.topic is not None:
            _check_topic(raw, self.topic, tuple(_POSE_TYPES), "pose topic")
            t, T, label = _topic_series(raw, self.topic, stamp)
            return PoseSeries(T, t / 1e9, "m", f"{raw.path}: {self.topic} ({label})")
        _check_topic(raw, self.camera_info, (_CAMERA_INFO_TYPE,), "camera info topic")
        return _camera_info(raw, self.camera_info, stamp)


def _check_options(stamp: str, max_gap) -> float:
    if stamp not in ("header", "record"):
        raise ValueError(f"stamp: expected 'header' or 'record', got {stamp!r}")
    if max_gap is None:
        return np.inf
    max_gap = float(max_gap)
    if not max_gap > 0:
        raise ValueError(f"max_gap: expected a positive number of seconds, got {max_gap}")
    return max_gap


def _read_many(path, requests: list[_Request], stamp: str = "header", max_gap=None) -> list:
    """Several series from one pass over the bag."""
    max_gap = _check_options(stamp, max_gap)
    raw = _load(path, lambda topic, typ: any(r.wants(topic, typ) for r in requests))
    return [r.extract(raw, stamp, max_gap) for r in requests]


def read_bag(
    path: str | Path,
    frames: tuple[str, str] | str | None = None,
    *,
    topic: str | None = None,
    camera_info: str | None = None,
    stamp: str = "header",
    max_gap: float | None = None,
    tf_topics: tuple[str, ...] = ("/tf", "/tf_static"),
) -> PoseSeries | CameraInfo:
    """Pose series or camera intrinsics from a ROS 1 ``.bag`` or a ROS 2 bag (its directory, or an
    ``.mcap`` / ``.db3`` file). Needs ``pip install jaxcal[ros]``.

    Give exactly one of:

    * ``frames=(parent, child)`` (or ``"parent:child"``): ``T_parent_child`` from ``/tf`` and
      ``/tf_static``, composed through the intermediate frames of the TF tree (up from ``parent``
      and ``child`` to their common ancestor), static links included. The stamps are those of the
      updates of the moving link nearest ``child`` (the child's own link unless it is static).
      Every other moving link of the chain is interpolated at those stamps (slerp for the rotation,
      linear for the position). It is never extrapolated: stamps outside a link's time range (or,
      with ``max_gap``, between two of its updates more than ``max_gap`` seconds apart) are dropped,
      with a warning saying how many and why, as tf2 refuses such look-ups. A static link keeps its
      last published value whatever its stamp. A chain of static links only gives one pose.
    * ``topic=``: a ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
      ``TransformStamped`` or ``nav_msgs/Odometry`` topic: ``T_frame_id_pose`` (the pose or
      child frame in the header's ``frame_id``).
    * ``camera_info=``: a ``sensor_msgs/CameraInfo`` topic: :class:`CameraInfo`.

    Args:
        path: the bag.
        stamp: ``"header"`` (the messages' own ``header.stamp``, the measurement time) or
            ``"record"`` (when the recorder received them).
        max_gap: see ``frames``; ``None``: no limit.
        tf_topics: where the TF messages are (static if the name ends in ``tf_static``).

    Returns:
        :class:`~jaxcal.io.PoseSeries` (``T`` ``(N, 4, 4)``, ``t`` ``(N,)`` strictly increasing
        seconds, of repeated stamps the last message; ``unit="m"``), or :class:`CameraInfo`.

    Raises:
        ImportError: ``rosbags`` is not installed. FileNotFoundError: no such bag.
        ValueError: not a bag; a missing frame or topic (the message lists what the bag has); a
            topic of another type; frames not connected; a non-unit quaternion.

    A bag cut short is read up to its last complete record, with a :class:`BagTruncatedWarning`.
    """
    return _read_many(path, [_Request(frames, topic, camera_info, tf_topics)], stamp, max_gap)[0]


@dataclasses.dataclass(frozen=True)
class BagInfo:
    """What a bag holds (:func:`bag_info`); times in seconds, rates in Hz (``nan`` for one message).

    Attributes:
        topics: one ``(name, type, count, rate, start, end)`` per topic (record times).
        tf: one ``(parent, child, static, count, rate, start, end)`` per TF link (header stamps).
        truncated: why reading stopped early, or ``None``.
    """

    path: str
    format: str
    start: float
    end: float
    topics: tuple[tuple[str, str, int, float, float, float], ...]
    tf: tuple[tuple[str, str, bool, int, float, float, float], ...]
    truncated: str | None = None

    @property
    def duration(self) -> float:
        return self.end - self.start

    def summary(self) -> str:
        n = sum(x[2] for x in self.topics)
        lines = [
            f"{self.path}: {self.format}, {n} messages, {self.duration:.3f} s "
            f"({self.start:.3f} to {self.end:.3f})"
        ]
        if self.truncated:
            lines.append(f"  TRUNCATED: {self.truncated}")
        w = max([len(x[0]) for x in self.topics] + [5])
        wt = max([len(x[1]) for x in self.topics] + [4])
        lines.append(
            f"  {'topic':<{w}}  {'type':<{wt}}  {'count':>7}  {'rate Hz':>8}  {'duration s':>10}"
        )
        for name, typ, count, rate, t0, t1 in self.topics:
            lines.append(f"  {name:<{w}}  {typ:<{wt}}  {count:>7}  {_hz(rate)}  {t1 - t0:>10.3f}")
        if self.tf:
            wf = max(len(f"{p}->{c}") for p, c, *_ in self.tf)
            lines.append(
                f"  TF frames:\n  {'parent->child':<{wf}}  {'kind':<7}  {'count':>7}  "
                f"{'rate Hz':>8}  {'duration s':>10}"
            )
            for p, c, static, count, rate, t0, t1 in self.tf:
                lines.append(
                    f"  {p + '->' + c:<{wf}}  {'static' if static else 'dynamic':<7}  "
                    f"{count:>7}  {_hz(rate)}  {t1 - t0:>10.3f}"
                )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def _hz(rate: float) -> str:
    return f"{rate:>8.2f}" if np.isfinite(rate) else f"{'-':>8}"


def _rate(t: np.ndarray) -> float:
    return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")


def bag_info(path: str | Path, tf_topics: tuple[str, ...] = ("/tf", "/tf_static")) -> BagInfo:
    """Topics (type, count, rate, duration) and TF links (parent->child, static or not, count, rate)
    of a bag; see :func:`read_bag` for the formats. ``print(bag_info(path))`` shows a table."""
    raw = _load(
        path,
        lambda topic, typ: topic in tf_topics and typ in _TF_TYPES,
        all_stamps=True,
        stacklevel=4,
    )
    topics = []
    for name, typ in sorted(raw.types.items()):
        t = np.sort(np.asarray(raw.stamps.get(name, []), dtype=np.int64)) * 1e-9
        t0, t1 = (float(t[0]), float(t[-1])) if len(t) else (np.nan, np.nan)
        topics.append((name, typ.replace("/msg/", "/"), len(t), _rate(t), t0, t1))
    counts: dict[tuple[str, str], int] = defaultdict(int)
    for topic in tf_topics:
        for _, msg in raw.msgs.get(topic, []):
            for tr in msg.transforms:
                counts[(_frame(tr.header.frame_id), _frame(tr.child_frame_id))] += 1
    present = [k for k in tf_topics if k in raw.types]
    try:
        links = _tf_links(raw, present, "header") if counts else {}
    except ValueError:  # header stamps all zero: the record times then
        links = _tf_links(raw, present, "record")
    tf = []
    for key in sorted(links):
        link = links[key]
        t = link.t / 1e9
        tf.append(
            (
                link.parent,
                link.child,
                link.static,
                counts[key],
                np.nan if link.static else _rate(t),
                float(t[0]),
                float(t[-1]),
            )
        )
    all_t = [t for v in raw.stamps.values() for t in v]
    start, end = (min(all_t) * 1e-9, max(all_t) * 1e-9) if all_t else (np.nan, np.nan)
    return BagInfo(str(path), raw.format, start, end, tuple(topics), tuple(tf), raw.problem)
