"""Reading and writing sequences in the BundleSDF / YCBInEOAT layout."""

from gtr.io.sequence import Sequence, open_sequence, read_intrinsics
from gtr.io.writer import SequenceWriter

__all__ = ["Sequence", "SequenceWriter", "open_sequence", "read_intrinsics"]
