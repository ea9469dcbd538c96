"""Reports generated from runs: the paper's reproduction (``ftsmc reproduce``)."""
