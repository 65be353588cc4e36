#!/usr/bin/env python3
"""Time per operation family from a `perf record` profile (self time per symbol).

    perf record -F 499 -o P.data -- target/release/swindepth bench ...
    perf report -i P.data --stdio --no-children --sort dso,symbol > P.txt
    scripts/perf_families.py P.txt

The families are the rows of docs/performance.md's profile table; each symbol is put in the first
family whose pattern it matches (unmatched ones are "other", listed with --other).
"""
import re
import sys
from collections import defaultdict

FAMILIES = [
    ("matmul (gemm microkernels and packing)", r"gemm|nano_gemm|matrixmultiply"),
    ("window attention kernel", r"ops::window_attention"),
    ("bottleneck passes (resized convolution, resize)", r"ops::resize_conv|ops::resize"),
    ("convolution glue (padding, weight regrouping)", r"ops::conv"),
    ("GELU and LayerNorm kernels", r"ops::gelu|ops::layer_norm|ops::math"),
    ("view synthesis (projection, sampler, photometric)", r"ops::projection|ops::grid_sample|ops::photometric"),
    ("allocation, zero-fills, copies, page faults", r"mem(cpy|move|set)|malloc|free|realloc|calloc|_int_|alloc::|"
     r"clear_page|page_fault|do_anonymous|handle_mm|__mm|mmap|munmap|zap_|tlb|lru_|folio|rmqueue|"
     r"release_pages|copy_user|asm_exc|exc_page|sync_regs|raw_vec|vec::from_elem|to_vec|clone"),
    ("autodiff bookkeeping", r"burn_autodiff"),
    ("optimizer (Adam)", r"burn_optim|adam"),
    ("threads: hand-offs and waiting", r"rayon|crossbeam|futex|sched|yield|spin|park|__schedule|"
     r"pick_next|finish_task_switch|try_to_wake|syscall|entry_SYSCALL"),
    ("element-wise and reductions (burn-flex)", r"burn_flex|macerator|pulp|burn_backend|burn_tensor|burn_std"),
]


def main():
    path = sys.argv[1]
    show_other = "--other" in sys.argv
    totals = defaultdict(float)
    other = defaultdict(float)
    for line in open(path, errors="replace"):
        m = re.match(r"\s*([\d.]+)%\s+(\S+)\s+\[[.k]\]\s+(.*)", line)
        if not m:
            continue
        pct, dso, sym = float(m.group(1)), m.group(2), m.group(3).strip()
        name = f"{dso} {sym}"
        for fam, pat in FAMILIES:
            if re.search(pat, name):
                totals[fam] += pct
                break
        else:
            totals["other"] += pct
            other[name] += pct
    for fam, _ in FAMILIES + [("other", "")]:
        print(f"| {fam} | {totals[fam]:.1f}% |")
    if show_other:
        for name, pct in sorted(other.items(), key=lambda x: -x[1])[:25]:
            print(f"  {pct:5.2f}% {name}")


if __name__ == "__main__":
    main()
