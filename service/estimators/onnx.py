"""The one way this project opens an ONNX model: an ONNX Runtime CPU session for single-thread, low-latency serving.

Used by every runtime estimator, by the bundle loader's checks and by the training code's export checks, so that what
is checked is what serves.
"""

from __future__ import annotations

from pathlib import Path

import onnxruntime as ort


def make_session(model: str | Path | bytes, threads: int = 1) -> ort.InferenceSession:
    """An ONNX Runtime CPU session: `threads` intra-op threads, sequential execution, full graph optimisation."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3  # warnings about unused initialisers etc. are not the user's business
    src = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(src, sess_options=opts, providers=["CPUExecutionProvider"])
