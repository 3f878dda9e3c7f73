"""User samples read from .npy, .npz or .csv files and checked against the manifold."""

from __future__ import annotations

import math
import zipfile
import zlib
from pathlib import Path

import numpy as np
import torch

from otm.distributions.components import Distribution
from otm.manifolds import Manifold


class SampleFileError(ValueError):
    """A sample file that cannot be used; the message names the file, the row and the problem."""


def _read_csv(path: Path) -> np.ndarray:
    """Rows of comma-separated numbers; blank lines and lines starting with # are skipped."""
    rows, width = [], None
    raw = path.read_bytes()
    try:
        text_all = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise SampleFileError(f"{path}: not a text file (byte {raw[e.start]:#04x} at offset {e.start} is not "
                              f"UTF-8); a .csv must hold comma-separated numbers, one point per row") from None
    for line_no, line in enumerate(text_all.splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f.strip() for f in text.split(",")]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise SampleFileError(f"{path}: row {line_no}: {bad!r} is not a number") from None
        if width is None:
            width = len(values)
        elif len(values) != width:
            raise SampleFileError(f"{path}: row {line_no}: {len(values)} values, the first row has {width}")
        rows.append(values)
    if not rows:
        raise SampleFileError(f"{path}: no rows")
    return np.asarray(rows, dtype=np.float64)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


#: the first bytes of a file written by np.save (.npy) and of a zip archive (np.savez, .npz)
_MAGIC = {".npy": (b"\x93NUMPY", "a NumPy .npy file (np.save)"), ".npz": (b"PK", "a NumPy .npz archive (np.savez)")}


def _read_array(path: Path) -> np.ndarray:
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz", ".csv"):
        raise SampleFileError(f"{path}: unsupported file type {suffix!r} (use .npy, .npz or .csv)")
    try:
        size = path.stat().st_size
        if size == 0:
            what = _MAGIC[suffix][1] if suffix in _MAGIC else "comma-separated numbers, one point per row"
            raise SampleFileError(f"{path}: empty file (0 bytes); expected {what}")
        if suffix == ".csv":
            return _read_csv(path)
        magic, what = _MAGIC[suffix]
        with path.open("rb") as f:
            head = f.read(len(magic))
        if head != magic:
            raise SampleFileError(f"{path}: not {what}: it does not start with the {suffix} header")
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            with np.load(path, allow_pickle=False) as z:
                keys = list(z.files)
                if not keys:
                    raise SampleFileError(f"{path}: holds no arrays; save the samples with np.savez(path, samples=x)")
                arr = z["samples" if "samples" in keys else keys[0]] if len(keys) == 1 or "samples" in keys else None
    except SampleFileError:
        raise
    except ValueError as e:
        if "allow_pickle" in str(e) or "pickled" in str(e):
            raise SampleFileError(f"{path}: holds a pickled object array, which is not read (allow_pickle=False); "
                                  f"save a numeric array, e.g. np.save(path, x.astype(float))") from None
        raise SampleFileError(f"{path}: cannot be read as {suffix} ({e})") from None
    except (EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise SampleFileError(f"{path}: cannot be read as {suffix}, the file looks truncated or damaged "
                              f"({type(e).__name__}: {e})") from None
    except OSError as e:
        raise SampleFileError(f"{path}: cannot be read ({e.strerror or e})") from None
    if arr is None:
        raise SampleFileError(f"{path}: holds arrays {keys}; keep one, or name it 'samples'")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise SampleFileError(f"{path}: holds {arr.dtype} values, expected real numbers")
    return arr.astype(np.float64)


def load_samples(manifold: Manifold, path: str | Path) -> torch.Tensor:
    """Points in the manifold's native representation from a file: one point per row.

    A row holds prod(point_shape) numbers (S1: the angle; SE(2): x, y, theta; SO(3): the 9 entries
    of R, row-major; .npy/.npz may also be shaped (n, *point_shape)). Angles must lie in [0, 2pi)
    and rotations must be orthogonal with det 1 (tolerance 1e-4); rows are counted from 1.
    """
    path = Path(path).expanduser()
    if path.is_dir():
        raise SampleFileError(f"{path}: is a directory; give a .npy, .npz or .csv file of samples")
    if not path.is_file():
        raise SampleFileError(f"{path}: no such file")
    arr = _read_array(path)
    if arr.ndim == 0 or arr.shape[0] < 2:
        raise SampleFileError(f"{path}: needs at least 2 rows (points), got shape {arr.shape}")
    per_point = math.prod(manifold.point_shape)
    n = arr.shape[0]
    if arr.reshape(n, -1).shape[1] != per_point:
        raise SampleFileError(f"{path}: each row must hold {per_point} number(s) for {manifold} (a point is "
                              f"{manifold.point_shape or 'a scalar'}), got shape {arr.shape}")
    z = torch.from_numpy(arr.reshape(n, *manifold.point_shape))
    reason = manifold.validate_points(z)
    if reason is not None:
        raise SampleFileError(f"{path}: {reason}")
    return z.to(torch.get_default_dtype())


class Samples(Distribution):
    """The empirical distribution of user samples; draws resample the rows with replacement."""

    finite = True

    def __init__(self, manifold: Manifold, path: str, points: torch.Tensor | None = None):
        super().__init__(manifold)
        self.path = str(path)
        self.points = load_samples(manifold, path) if points is None else points

    def sample(self, n, generator=None):
        idx = torch.randint(self.points.shape[0], (n,), generator=generator)
        return self.points[idx]

    def split(self, share, generator=None):
        """(the rows training resamples, the ``share`` of rows set aside for held-out work), drawn at random;
        share 0: both are every row."""
        if share <= 0:
            return self, self
        n = self.points.shape[0]
        k = int(round(share * n))
        if not 1 <= k < n:
            raise SampleFileError(f"{self.path}: {n} rows leave no rows on one side of a held-out share of "
                                  f"{share} (data.held_out)")
        perm = torch.randperm(n, generator=generator)
        return (Samples(self.manifold, self.path, self.points[perm[k:]]),
                Samples(self.manifold, self.path, self.points[perm[:k]]))
