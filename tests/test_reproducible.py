"""One input, one result on every x86-64 CPU: XLA:CPU's instruction set is capped at AVX2 when
jaxsinter is imported (jaxsinter/xla_flags.py says why)."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxsinter import xla_flags

ROOT = Path(__file__).resolve().parents[1]
X86 = xla_flags.is_x86_64()


def test_the_cap_is_added_once_a_users_cap_is_kept_and_other_cpus_are_left_alone():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert xla_flags.cap_cpu_isa(env, "x86_64", lambda: False)
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {xla_flags.MAX_ISA_FLAG}"
    assert not xla_flags.cap_cpu_isa(env, "x86_64", lambda: False)  # not twice
    own = {"XLA_FLAGS": "--xla_cpu_max_isa=AVX512"}
    assert not xla_flags.cap_cpu_isa(own, "x86_64", lambda: False) and own["XLA_FLAGS"] == "--xla_cpu_max_isa=AVX512"
    arm = {}
    assert not xla_flags.cap_cpu_isa(arm, "aarch64", lambda: False) and arm == {}
    late = {}
    with pytest.warns(RuntimeWarning, match="XLA_FLAGS=--xla_cpu_max_isa=AVX2"):
        assert not xla_flags.cap_cpu_isa(late, "x86_64", lambda: True)
    assert late == {}


@pytest.mark.skipif(not X86, reason="the cap is an x86-64 instruction set")
def test_importing_jaxsinter_caps_the_instruction_set_of_this_process():
    assert "xla_cpu_max_isa" in os.environ.get("XLA_FLAGS", "")


STUDY = ROOT / "notebooks" / "mlcc_results"
# the study's first variant packed as `jaxsinter sweep L20.toml --vary heating_rate=50,5 --seeds 3`
# packed it (seeds equalised to the smallest film's count, which the file holds)
REPACK = """
import os
import sys
os.sched_setaffinity(0, {int(sys.argv[2])})  # before jax starts its thread pools
import numpy as np
from jaxsinter.mlcc import sweep
from jaxsinter.mlcc.sweep_file import stored_packings
variants = sweep.build_variants(sweep.load_config(sys.argv[1] + "/L20.toml"), sweep.parse_vary(["heating_rate=50,5"]), 3)
ref = stored_packings(sys.argv[1] + "/L20_r50_r5.h5", len(variants))[0]
pk = sweep.make_packing(variants[0].config, n_target=ref.n)
print(int(np.array_equal(pk.positions_m, ref.positions_m)), np.abs(pk.radii_m / ref.radii_m - 1).max(),
      np.abs(pk.positions_m - ref.positions_m).max())
"""


@pytest.mark.skipif(not X86, reason="the stored film was packed on an x86-64 CPU")
def test_the_stored_20um_film_packs_again_to_the_same_positions():
    """The first film of the 20 µm study (notebooks/mlcc_results/L20_r50_r5.h5: seed 0, 3 880
    particles), packed on one core of an AVX2 CPU, packs again to the same positions bit for bit
    on one core of this CPU (an AVX-512 CPU without the cap: positions up to 20 µm apart). The
    radii are drawn by numpy on the host, whose own SIMD kernels may differ by an ulp or two
    (measured 4.4e-16 relative). One core, because XLA's YNNPACK fusions split reductions by the
    thread pool (a film packed on two cores differs)."""
    core = min(os.sched_getaffinity(0))
    r = subprocess.run([sys.executable, "-c", REPACK, str(STUDY), str(core)], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    same, radii, positions = r.stdout.split()
    assert same == "1", f"positions differ by up to {positions} m"
    assert float(radii) < 1e-15
