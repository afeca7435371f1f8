"""Retrieval over L2-normalised descriptors: checks, exact and approximate top-k, index build/save/load.

NumPy and faiss only (faiss imported when an index is first made), no torch. Every result follows
one ordering rule: best inner product first, equal scores towards the lower database index.
"""

from __future__ import annotations

from .checks import DescriptorError, check_descriptors
from .index import Index, search

__all__ = ["DescriptorError", "Index", "check_descriptors", "search"]
