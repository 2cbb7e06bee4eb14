"""Test configuration shared by the whole suite.

The XLA CPU flag must be set before JAX initializes its backend (SPEC §9): it makes MJX 5-60x
faster on CPU. Tests run on float32 CPU with a fixed number of host devices.
"""

import os

flags = os.environ.get("XLA_FLAGS", "")
if "--xla_cpu_use_fusion_emitters" not in flags:
    os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_use_fusion_emitters=false").strip()
