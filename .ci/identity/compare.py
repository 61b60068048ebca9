"""Compare two output trees of ``user_session.sh`` file by file, bit for bit.

Usage::

    python .ci/identity/compare.py A B [--ignore-attr NAME ...] [--diff-lines K]

Every path under A and B is compared: the same relative paths (extra or missing
ones are differences), the same permission bits, then the content by type:

- HDF5 (``.h5``): groups, datasets (dtype, shape, chunking, filters and the values
  bit for bit) and attributes (object references by the names they point to; a
  string attribute that holds JSON is compared as JSON, below).
- JSON, YAML: the parsed values, type and value exact, with the keys of
  ``IGNORED_KEYS`` left out (reported); key order is reported, not a difference.
- GSD: every chunk of every frame (``gsd.fl``), and every frame's configuration,
  particle arrays and log through ``gsd.hoomd``; the header's application name
  (a version string) is reported, not compared.
- NPZ: every array bit for bit (a string array holding JSON compared as JSON; an
  array named like an ignored key left out).
- PNG: the decoded pixels; MP4: every decoded frame, and fps and size.
- Parquet: the table and its schema (its key-value metadata as JSON).
- CSV, TXT, MD, logs (``.out``, ``.err``, ``.log``, ``.rc``): the text after the
  masks of ``TEXT_MASKS`` (wall times and rates only) and ``DROPPED_LINES``.
- Anything else (PDF included: the session sets SOURCE_DATE_EPOCH): byte for byte.

The absolute root of each tree is replaced by ``<ROOT>`` in every string before
comparing, so absolute paths inside the tree compare by their relative part.
Prints one line per file and ends with ``N files compared, M agree``; exits 1 if
any differ, 0 otherwise.
"""
from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import stat
import sys
from pathlib import Path

import numpy as np

# ----------------------------------------------------------------- what is ignored

#: JSON/YAML keys (at any depth, also inside JSON held in HDF5 attributes and NPZ
#: strings) whose values are wall-clock times, timestamps, rates, hosts, pids or
#: versions: they differ between two runs of the same code.
IGNORED_KEYS = {
    "started": "timestamp",
    "ended": "timestamp",
    "written": "timestamp (checkpoint written at)",
    "wall_time_s": "wall time",
    "timing": "wall-clock durations of the run's parts, and rates and counts from them",
    "agent_steps_per_s": "rate (agent-steps per wall second)",
    "host": "hostname",
    "platform": "host OS and kernel string",
    "pid": "process id",
    "versions": "versions of taichi-school, its kernels' hash, Taichi, NumPy, Python (+ host, pid)",
}

#: Regular expressions masked in text files: (pattern, replacement, why).
TEXT_MASKS = [
    (re.compile(r"\b\d+(?:\.\d+)?(?:e[+-]\d+)? agent-steps/s(?! \(--rate\))"), "<RATE> agent-steps/s",
     "rate (agent-steps per wall second; not the --rate given to --dry-run)"),
    (re.compile(r"ETA \d+:\d\d:\d\d"), "ETA <T>", "progress line's estimated time left"),
    (re.compile(r"(\(t = [^,()]+, )\d+(?:\.\d+)? s(, )"), r"\1<WALL> s\2",
     "wall seconds of a completed run, '(t = 60, 28.1 s, ...)'"),
    (re.compile(r"(frames, t = [^,()]+, )\d+(?:\.\d+)? s\)"), r"\1<WALL> s)",
     "wall seconds of a rendered movie, '(13 frames, t = 0 .. 12, 5.2 s)'"),
    (re.compile(r"(\) completed in )\d+(?:\.\d+)? s\b"), r"\1<WALL> s",
     "wall seconds of a sweep job, 'job ... completed in 10 s'"),
    (re.compile(r"wall time: .* of job runs in all \(this command: [^)]*\)"),
     "wall time: <WALL> of job runs in all (this command: <WALL>)",
     "report.md's wall times"),
    (re.compile(r"agent-steps/s of the jobs: \S+ - \S+"), "agent-steps/s of the jobs: <RATE> - <RATE>",
     "report.md's range of job rates"),
    (re.compile(r"^(- versions: ).*$", re.M), r"\1<VERSIONS>", "report.md's versions, host and pid"),
]
#: A table whose header's last column is this: that column's values are rates.
RATE_COLUMN = "agent-steps/s"

#: Lines dropped from text files before comparing: (pattern, why).
DROPPED_LINES = [
    (re.compile(r"^\[W [\d/ :.]+\] \[(offline_cache\.h:run|kernel_compilation_manager\.cpp:dump)@\d+\] "
                r"Lock .*ticache\.lock failed"),
     "Taichi's warning that another process held its kernel-cache lock"),
]

TEXT_SUFFIXES = {".csv", ".txt", ".md", ".out", ".err", ".log", ".rc"}
JSON_SUFFIXES = {".json"}
YAML_SUFFIXES = {".yaml", ".yml"}


class Tree:
    """One output tree: its root and the strings that stand for it."""

    def __init__(self, root: Path):
        self.root = root
        self.roots = sorted({str(root), os.path.realpath(root)}, key=len, reverse=True)

    def norm(self, s: str) -> str:
        for r in self.roots:
            s = s.replace(r, "<ROOT>")
        return s

    def norm_bytes(self, b: bytes) -> bytes:
        for r in self.roots:
            b = b.replace(r.encode(), b"<ROOT>")
        return b


class Result:
    def __init__(self):
        self.diffs: list[str] = []
        self.notes: list[str] = []

    def diff(self, msg: str):
        self.diffs.append(msg)

    def note(self, msg: str):
        if msg not in self.notes:
            self.notes.append(msg)


# ----------------------------------------------------------------- JSON-like values

def _same_scalar(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))
    return a == b


def compare_values(a, b, ta: Tree, tb: Tree, res: Result, where: str, ignored: set):
    """Recursively compare parsed JSON/YAML values, leaving out IGNORED_KEYS."""
    if isinstance(a, dict) and isinstance(b, dict):
        ka = [k for k in a if k not in IGNORED_KEYS]
        kb = [k for k in b if k not in IGNORED_KEYS]
        ignored.update(k for k in list(a) + list(b) if k in IGNORED_KEYS)
        for k in ka:
            if k not in b:
                res.diff(f"{where}.{k}: only in A")
        for k in kb:
            if k not in a:
                res.diff(f"{where}.{k}: only in B")
        common_a = [k for k in ka if k in b]
        common_b = [k for k in kb if k in a]
        if common_a != common_b:
            res.note(f"key order differs at {where or '/'}")
        for k in common_a:
            compare_values(a[k], b[k], ta, tb, res, f"{where}.{k}", ignored)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            res.diff(f"{where}: list of {len(a)} vs {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            compare_values(x, y, ta, tb, res, f"{where}[{i}]", ignored)
    elif isinstance(a, str) and isinstance(b, str):
        na, nb = ta.norm(a), tb.norm(b)
        if na != nb:
            ja, jb = _maybe_json(na), _maybe_json(nb)
            if ja is not None and jb is not None:
                compare_values(ja, jb, ta, tb, res, f"{where}(json)", ignored)
            else:
                res.diff(f"{where}: {_short(na)} vs {_short(nb)}")
    elif not _same_scalar(a, b):
        res.diff(f"{where}: {_short(a)} vs {_short(b)}")


def _maybe_json(s: str):
    s2 = s.strip()
    if not s2 or s2[0] not in "{[":
        return None
    try:
        return json.loads(s2)
    except ValueError:
        return None


def _short(v, n=120) -> str:
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


def compare_json_strings(sa: str, sb: str, ta, tb, res, where, ignored):
    """Two strings that may hold JSON: as JSON when both parse, else as text."""
    na, nb = ta.norm(sa), tb.norm(sb)
    if na == nb:
        ja = _maybe_json(na)
        if ja is not None:  # equal text still reports what it holds that the rules ignore
            compare_values(ja, ja, ta, tb, Result(), where, ignored)
        return
    ja, jb = _maybe_json(na), _maybe_json(nb)
    if ja is not None and jb is not None:
        compare_values(ja, jb, ta, tb, res, where, ignored)
    else:
        res.diff(f"{where}: {_short(na)} vs {_short(nb)}")


def cmp_json(pa, pb, ta, tb, res):
    ignored: set = set()
    compare_values(json.loads(pa.read_text()), json.loads(pb.read_text()), ta, tb, res, "", ignored)
    if ignored:
        res.note("ignored keys: " + ", ".join(sorted(ignored)))


def cmp_yaml(pa, pb, ta, tb, res):
    import yaml
    ignored: set = set()
    compare_values(yaml.safe_load(pa.read_text()), yaml.safe_load(pb.read_text()), ta, tb, res, "", ignored)
    if ignored:
        res.note("ignored keys: " + ", ".join(sorted(ignored)))
    if ta.norm(pa.read_text()) != tb.norm(pb.read_text()) and not res.diffs:
        res.note("text differs, values agree")


# ----------------------------------------------------------------- arrays

def compare_arrays(a: np.ndarray, b: np.ndarray, res: Result, where: str):
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        res.diff(f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}")
        return
    if a.dtype.kind == "O":
        if not all(_obj_equal(x, y) for x, y in zip(a.ravel(), b.ravel())):
            res.diff(f"{where}: object values differ")
        return
    if a.tobytes() == b.tobytes():
        return
    msg = f"{where}: values differ"
    if a.dtype.kind in "fciub" and a.size:
        neq = a != b
        if a.dtype.kind in "fc":
            neq &= ~(np.isnan(a) & np.isnan(b))
        n = int(np.count_nonzero(neq))
        if n == 0:
            msg += " (only in the bits of NaN or -0.0)"
        else:
            msg += f" ({n} of {a.size} elements"
            if a.dtype.kind in "fiu":
                with np.errstate(all="ignore"):
                    d = np.abs(a.astype(np.float64) - b.astype(np.float64))[neq]
                msg += f", max |diff| {np.nanmax(d) if d.size else 0:.3g}"
            msg += ")"
    res.diff(msg)


def _obj_equal(x, y) -> bool:
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        x, y = np.asarray(x), np.asarray(y)
        return x.shape == y.shape and all(_obj_equal(p, q) for p, q in zip(x.ravel(), y.ravel()))
    return type(x) is type(y) and x == y


# ----------------------------------------------------------------- HDF5

def cmp_h5(pa, pb, ta, tb, res, ignore_attrs):
    import h5py

    ignored: set = set()
    with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
        def names(f):
            out = {"/": f}
            f.visititems(lambda n, o: out.__setitem__("/" + n, o))
            return out
        na, nb = names(fa), names(fb)
        for n in sorted(set(na) - set(nb)):
            res.diff(f"{n}: only in A")
        for n in sorted(set(nb) - set(na)):
            res.diff(f"{n}: only in B")
        for n in sorted(set(na) & set(nb)):
            oa, ob = na[n], nb[n]
            if type(oa) is not type(ob):
                res.diff(f"{n}: {type(oa).__name__} vs {type(ob).__name__}")
                continue
            if isinstance(oa, h5py.Dataset):
                for prop in ("chunks", "compression", "compression_opts", "shuffle", "maxshape", "fillvalue"):
                    va, vb = getattr(oa, prop), getattr(ob, prop)
                    if not _obj_equal(va, vb) and not (va is None and vb is None):
                        res.diff(f"{n}: {prop} {va!r} vs {vb!r}")
                if oa.dtype != ob.dtype or oa.shape != ob.shape:
                    res.diff(f"{n}: {oa.dtype}{oa.shape} vs {ob.dtype}{ob.shape}")
                else:
                    va, vb = oa[()], ob[()]
                    if oa.dtype.kind == "O" or h5py.check_dtype(ref=oa.dtype) is not None:
                        va, vb = _h5_norm(fa, va, ta), _h5_norm(fb, vb, tb)
                        if not _obj_equal(va, vb):
                            res.diff(f"{n}: values differ")
                    else:
                        compare_arrays(np.asarray(va), np.asarray(vb), res, n)
            aa, ab = dict(oa.attrs.items()), dict(ob.attrs.items())
            for k in sorted(set(aa) | set(ab)):
                where = f"{n}@{k}"
                if k in IGNORED_KEYS:
                    ignored.add(k)
                    continue
                if k in ignore_attrs:
                    if k in aa and k in ab and not _obj_equal(_h5_norm(fa, aa[k], ta), _h5_norm(fb, ab[k], tb)):
                        res.note(f"attribute {k} differs (--ignore-attr), e.g. {where}")
                    continue
                if k not in ab:
                    res.diff(f"{where}: only in A")
                elif k not in aa:
                    res.diff(f"{where}: only in B")
                else:
                    _cmp_attr(fa, fb, aa[k], ab[k], ta, tb, res, where, ignored)
    if ignored:
        res.note("ignored keys (in JSON attributes): " + ", ".join(sorted(ignored)))


def _h5_norm(f, v, t: Tree):
    """An attribute or object value with references replaced by the paths they name."""
    import h5py
    if isinstance(v, h5py.Reference):
        return ("ref", f[v].name) if v else ("ref", None)
    if isinstance(v, bytes):
        return t.norm_bytes(v)
    if isinstance(v, str):
        return t.norm(v)
    if isinstance(v, np.void) and v.dtype.names:
        return tuple(_h5_norm(f, v[name], t) for name in v.dtype.names)
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "O" or v.dtype.names or h5py.check_dtype(ref=v.dtype) is not None:
            return ("array", v.shape, [_h5_norm(f, x, t) for x in v.ravel()])
        return ("array", str(v.dtype), v.shape, v.tobytes())
    if isinstance(v, np.generic):
        return ("scalar", str(v.dtype), v.tobytes())
    return v


def _cmp_attr(fa, fb, va, vb, ta, tb, res, where, ignored):
    if isinstance(va, (str, bytes)) and isinstance(vb, (str, bytes)) and type(va) is type(vb):
        sa = va.decode("utf-8", "replace") if isinstance(va, bytes) else va
        sb = vb.decode("utf-8", "replace") if isinstance(vb, bytes) else vb
        compare_json_strings(sa, sb, ta, tb, res, where, ignored)
        return
    if not _obj_equal(_h5_norm(fa, va, ta), _h5_norm(fb, vb, tb)):
        res.diff(f"{where}: {_short(va)} vs {_short(vb)}")


# ----------------------------------------------------------------- GSD

HOOMD_SECTIONS = {
    "configuration": ("step", "dimensions", "box"),
    "particles": ("N", "types", "typeid", "mass", "charge", "diameter", "body", "moment_inertia",
                  "position", "orientation", "velocity", "angmom", "image", "type_shapes"),
}


def cmp_gsd(pa, pb, ta, tb, res):
    import gsd.fl
    import gsd.hoomd

    with gsd.fl.open(str(pa), "r") as fa, gsd.fl.open(str(pb), "r") as fb:
        if (fa.schema, fa.schema_version) != (fb.schema, fb.schema_version):
            res.diff(f"schema {fa.schema} {fa.schema_version} vs {fb.schema} {fb.schema_version}")
        if fa.application != fb.application:
            res.note(f"application (version string) {fa.application!r} vs {fb.application!r}, not compared")
        if fa.nframes != fb.nframes:
            res.diff(f"{fa.nframes} vs {fb.nframes} frames")
        ca, cb = set(fa.find_matching_chunk_names("")), set(fb.find_matching_chunk_names(""))
        if ca != cb:
            res.diff(f"chunk names differ: only A {sorted(ca - cb)}, only B {sorted(cb - ca)}")
        for i in range(min(fa.nframes, fb.nframes)):
            for name in sorted(ca & cb):
                ea, eb = fa.chunk_exists(i, name), fb.chunk_exists(i, name)
                if ea != eb:
                    res.diff(f"frame {i} {name}: present {ea} vs {eb}")
                elif ea:
                    compare_arrays(fa.read_chunk(i, name), fb.read_chunk(i, name), res, f"frame {i} {name}")
    with gsd.hoomd.open(str(pa), "r") as ha, gsd.hoomd.open(str(pb), "r") as hb:
        for i, (xa, xb) in enumerate(zip(ha, hb)):
            for section, attrs in HOOMD_SECTIONS.items():
                for attr in attrs:
                    va = getattr(getattr(xa, section), attr, None)
                    vb = getattr(getattr(xb, section), attr, None)
                    if attr == "types" or attr == "type_shapes":
                        if va != vb:
                            res.diff(f"hoomd frame {i} {section}.{attr}: {va!r} vs {vb!r}")
                    elif va is not None or vb is not None:
                        compare_arrays(np.asarray(va), np.asarray(vb), res, f"hoomd frame {i} {section}.{attr}")
            la, lb = xa.log, xb.log
            if set(la) != set(lb):
                res.diff(f"hoomd frame {i} log keys {sorted(la)} vs {sorted(lb)}")
            for k in sorted(set(la) & set(lb)):
                compare_arrays(np.asarray(la[k]), np.asarray(lb[k]), res, f"hoomd frame {i} log {k}")


# ----------------------------------------------------------------- NPZ, images, movies, parquet

def cmp_npz(pa, pb, ta, tb, res):
    ignored: set = set()
    with np.load(pa, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
        if za.files != zb.files:
            if sorted(za.files) == sorted(zb.files):
                res.note("array order differs")
            else:
                res.diff(f"arrays only in A {sorted(set(za.files) - set(zb.files))}, "
                         f"only in B {sorted(set(zb.files) - set(za.files))}")
        for k in sorted(set(za.files) & set(zb.files)):
            if k in IGNORED_KEYS:
                ignored.add(k)
                continue
            a, b = za[k], zb[k]
            if a.dtype.kind == "U" and b.dtype.kind == "U" and a.shape == () and b.shape == ():
                compare_json_strings(str(a), str(b), ta, tb, res, k, ignored)
                if a.dtype != b.dtype and str(ta.norm(str(a))) == str(tb.norm(str(b))):
                    res.diff(f"{k}: {a.dtype} vs {b.dtype}")
            else:
                compare_arrays(a, b, res, k)
    if ignored:
        res.note("ignored keys (in JSON strings): " + ", ".join(sorted(ignored)))


def cmp_png(pa, pb, ta, tb, res):
    import imageio.v3 as iio
    compare_arrays(iio.imread(pa), iio.imread(pb), res, "pixels")


def cmp_mp4(pa, pb, ta, tb, res):
    import imageio.v3 as iio
    ma, mb = iio.immeta(pa, plugin="FFMPEG"), iio.immeta(pb, plugin="FFMPEG")
    for k in ("fps", "size", "codec", "pix_fmt"):
        if ma.get(k) != mb.get(k):
            res.diff(f"{k} {ma.get(k)!r} vs {mb.get(k)!r}")
    fa = list(iio.imiter(pa, plugin="FFMPEG"))
    fb = list(iio.imiter(pb, plugin="FFMPEG"))
    if len(fa) != len(fb):
        res.diff(f"{len(fa)} vs {len(fb)} frames")
    for i, (x, y) in enumerate(zip(fa, fb)):
        compare_arrays(x, y, res, f"frame {i}")
    if pa.read_bytes() != pb.read_bytes():
        res.note("encoded bytes differ, decoded frames compared")
    else:
        res.note(f"{len(fa)} frames")


def cmp_parquet(pa, pb, ta, tb, res):
    try:
        import pyarrow.parquet as pq
    except ImportError:
        return cmp_bytes(pa, pb, ta, tb, res)
    a, b = pq.read_table(pa), pq.read_table(pb)
    if a.schema.remove_metadata() != b.schema.remove_metadata():
        res.diff(f"schema {a.schema.remove_metadata()} vs {b.schema.remove_metadata()}")
    elif not a.equals(b):
        res.diff("table values differ")
    ignored: set = set()
    mda = {k.decode(): v.decode() for k, v in (a.schema.metadata or {}).items()}
    mdb = {k.decode(): v.decode() for k, v in (b.schema.metadata or {}).items()}
    compare_values(mda, mdb, ta, tb, res, "metadata", ignored)
    if pa.read_bytes() != pb.read_bytes():
        res.note("bytes differ, table and metadata compared")


# ----------------------------------------------------------------- text and bytes

def mask_text(text: str, counts: dict) -> str:
    lines = []
    for line in text.splitlines(keepends=True):
        drop = next((why for pat, why in DROPPED_LINES if pat.search(line)), None)
        if drop:
            counts[drop] = counts.get(drop, 0) + 1
            continue
        lines.append(line)
    text = "".join(lines)
    for pat, rep, why in TEXT_MASKS:
        text, k = pat.subn(rep, text)
        if k:
            counts[why] = counts.get(why, 0) + k
    out, rate_col = [], None
    for line in text.splitlines(keepends=True):
        body = line.rstrip("\n")
        if body.rstrip().endswith(RATE_COLUMN) and len(body.split()) > 1:
            rate_col = body.rstrip().rfind(RATE_COLUMN)
        elif rate_col is not None and body.strip() == "":
            rate_col = None
        elif rate_col is not None and len(body) > rate_col:
            tail = body[rate_col:]
            if re.fullmatch(r"\s*[-+]?(\d+(\.\d*)?(e[+-]?\d+)?|nan|inf)?\s*", tail):
                if tail.strip():
                    counts["rate column of a status table"] = counts.get("rate column of a status table", 0) + 1
                line = body[:rate_col] + "<RATE>" + line[len(body):]
        out.append(line)
    return "".join(out)


def cmp_text(pa, pb, ta, tb, res):
    try:
        xa, xb = pa.read_text(), pb.read_text()
    except UnicodeDecodeError:
        return cmp_bytes(pa, pb, ta, tb, res)
    ca: dict = {}
    cb: dict = {}
    ma, mb = mask_text(ta.norm(xa), ca), mask_text(tb.norm(xb), cb)
    if ma != mb:
        la, lb = ma.splitlines(), mb.splitlines()
        bad = [i for i in range(max(len(la), len(lb)))
               if (la[i] if i < len(la) else None) != (lb[i] if i < len(lb) else None)]
        res.diff(f"{len(bad)} line(s) differ ({len(la)} vs {len(lb)} lines)")
        for i in bad[:DIFF_LINES]:
            res.diff(f"  line {i + 1}: A {_short(la[i] if i < len(la) else '<none>', 200)}")
            res.diff(f"  line {i + 1}: B {_short(lb[i] if i < len(lb) else '<none>', 200)}")
    masked = sorted(set(ca) | set(cb))
    if masked:
        res.note("masked: " + "; ".join(masked))


def cmp_bytes(pa, pb, ta, tb, res):
    a, b = pa.read_bytes(), pb.read_bytes()
    if a == b:
        return
    if ta.norm_bytes(a) == tb.norm_bytes(b):
        res.note("same once the tree roots are replaced")
        return
    n = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    res.diff(f"bytes differ ({len(a)} vs {len(b)} bytes, first at offset {n})")


def kind_of(path: Path) -> str:
    s = path.suffix.lower()
    if s in (".h5", ".hdf5"):
        return "hdf5"
    if s in JSON_SUFFIXES:
        return "json"
    if s in YAML_SUFFIXES:
        return "yaml"
    if s == ".gsd":
        return "gsd"
    if s == ".npz":
        return "npz"
    if s == ".png":
        return "png"
    if s == ".mp4":
        return "mp4"
    if s == ".parquet":
        return "parquet"
    if s in TEXT_SUFFIXES:
        return "text"
    return "bytes"


DIFF_LINES = 5


def walk(root: Path):
    files, dirs = {}, set()
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        for d in dirnames:
            p = Path(dirpath) / d
            if p.is_symlink():
                files[str(rel / d)] = p
            else:
                dirs.add(str(rel / d))
        for f in filenames:
            files[str(rel / f)] = Path(dirpath) / f
    return files, dirs


def main(argv=None) -> int:
    global DIFF_LINES
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--ignore-attr", action="append", default=[], metavar="NAME",
                    help="an HDF5 attribute name to leave out (reported when it differs)")
    ap.add_argument("--diff-lines", type=int, default=5, help="differing lines shown per text file")
    args = ap.parse_args(argv)
    DIFF_LINES = args.diff_lines
    ta, tb = Tree(args.a.resolve()), Tree(args.b.resolve())

    print(f"A = {ta.root}\nB = {tb.root}")
    print("ignored JSON/YAML keys (any depth):")
    for k, why in IGNORED_KEYS.items():
        print(f"  {k}: {why}")
    print("text masks:")
    for pat, _, why in TEXT_MASKS:
        print(f"  {why}: /{pat.pattern}/")
    print(f"  the {RATE_COLUMN} column of a table whose header ends with it (status, report.md)")
    print("dropped text lines:")
    for pat, why in DROPPED_LINES:
        print(f"  {why}: /{pat.pattern}/")
    if args.ignore_attr:
        print("HDF5 attributes left out (--ignore-attr): " + ", ".join(args.ignore_attr))
    print()

    fa, da = walk(ta.root)
    fb, db = walk(tb.root)
    bad_dirs = 0
    for d in sorted(da - db):
        print(f"DIFF  {d}/: directory only in A")
        bad_dirs += 1
    for d in sorted(db - da):
        print(f"DIFF  {d}/: directory only in B")
        bad_dirs += 1
    total = agree = 0
    for rel in sorted(set(fa) | set(fb)):
        total += 1
        res = Result()
        if rel not in fb:
            res.diff("only in A")
        elif rel not in fa:
            res.diff("only in B")
        else:
            pa, pb = fa[rel], fb[rel]
            if pa.is_symlink() or pb.is_symlink():
                la = ta.norm(os.readlink(pa)) if pa.is_symlink() else None
                lb = tb.norm(os.readlink(pb)) if pb.is_symlink() else None
                if la != lb:
                    res.diff(f"link {la!r} vs {lb!r}")
            else:
                ma, mb = stat.S_IMODE(pa.stat().st_mode), stat.S_IMODE(pb.stat().st_mode)
                if ma != mb:
                    res.diff(f"mode {ma:o} vs {mb:o}")
                kind = kind_of(pa)
                try:
                    if kind == "hdf5":
                        cmp_h5(pa, pb, ta, tb, res, set(args.ignore_attr))
                    else:
                        {"json": cmp_json, "yaml": cmp_yaml, "gsd": cmp_gsd, "npz": cmp_npz, "png": cmp_png,
                         "mp4": cmp_mp4, "parquet": cmp_parquet, "text": cmp_text,
                         "bytes": cmp_bytes}[kind](pa, pb, ta, tb, res)
                except Exception as exc:  # an unreadable file is a difference, not a crash
                    res.diff(f"could not compare as {kind}: {type(exc).__name__}: {exc}")
                res.notes.insert(0, kind)
        if res.diffs:
            print(f"DIFF  {rel}: {res.diffs[0]}" + (f"  [{'; '.join(res.notes)}]" if res.notes else ""))
            for d in res.diffs[1:40]:
                print(f"        {d}")
            if len(res.diffs) > 40:
                print(f"        ... {len(res.diffs) - 40} more")
        else:
            agree += 1
            print(f"same  {rel}  [{'; '.join(res.notes)}]")
    print()
    print(f"{total} files compared, {agree} agree" + (f"; {bad_dirs} directories differ" if bad_dirs else ""))
    return 0 if agree == total and not bad_dirs else 1


if __name__ == "__main__":
    sys.exit(main())
