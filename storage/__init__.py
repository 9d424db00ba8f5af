"""The zarr run store: frames, per-frame results, resumable progress."""

from storage.store import FrameResult, RunStatus, RunStore, StoreError

__all__ = ["FrameResult", "RunStatus", "RunStore", "StoreError"]
