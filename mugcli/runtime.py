"""onnxruntime sessions: created in one place, plus MugNet, the MUG network at run time."""
from __future__ import annotations

import logging
import os
from pathlib import Path

from .errors import MugError

log = logging.getLogger(__name__)

DEFAULT_THREADS = int(os.environ.get("MUG_THREADS", "0")) or min(4, os.cpu_count() or 1)


def create_session(path: str | Path, threads: int = DEFAULT_THREADS, rebuild_hint: str = ""):
    """An onnxruntime CPU session for the model at `path`.

    Spinning is off: several sessions share the few cores of a laptop, and idle spinning threads
    steal CPU from the session that is working (measured ~30 % on 2 cores, see DESIGN.md).
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise MugError(f"{path}: model file not found; {rebuild_hint or 'reinstall mugcli or pass the right path'}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors on a corrupt file
        raise MugError(f"{path}: cannot load ONNX model ({str(exc).splitlines()[0][:120]}); "
                       f"{rebuild_hint or 'reinstall mugcli'}") from exc
