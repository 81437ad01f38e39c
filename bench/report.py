"""Markdown tables of an ``ocra bench --compare-reference`` result (the JSON's numbers, rounded)."""

from __future__ import annotations

import time


def _f(x, nd=2) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "**no**"
    if isinstance(x, float):
        if x != x:
            return "-"
        if abs(x) >= 1000:
            return f"{x:,.0f}"
        return f"{x:.{nd}f}"
    return str(x)


def _live_rows(live: dict) -> list[str]:
    names = {
        "reference_slsqp": "reference SLSQP (JAX/PyRoki), reference loss",
        "slsqp_reference_loss": "ours SLSQP, same settings, reference loss",
        "slsqp_exact_loss": "ours SLSQP, same settings, exact loss",
        "slsqp_exact_loss_default": "ours SLSQP, product settings (ftol 1e-6), exact loss",
        "warm_lbfgs_exact_loss": "ours warm L-BFGS (product default), exact loss",
        "multistart_k16": "ours multi-start K=16 (L-BFGS), exact loss",
        "retargeter_end_to_end": "ours Retargeter.solve end to end (product default), exact loss",
    }
    rows = []
    for chain_key, label in (("reference_chain", "reference chain"), ("default_chain", "default chain")):
        part = live.get(chain_key)
        if not part:
            continue
        for key, v in part["solvers"].items():
            rows.append(
                f"| {names.get(key, key)}, {label} | {_f(v['median_ms'], 3)} | {_f(v['p99_ms'], 3)} | "
                f"{_f(v.get('median_vs_reference_single'))} | {_f(v['ee_error_median_mm'], 1)} | {_f(v['evaluations_median'], 0)} |"
            )
    return rows


def markdown_report(res: dict) -> str:
    m = res["machine"]
    la = res.get("load_average", {})
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {m.get('processor')} ({m.get('platform')}), torch {m.get('torch')}, "
        f"{m.get('threads')} threads, device {m.get('device')}{' (' + m['gpu'] + ')' if m.get('gpu') else ''}; "
        f"load average at start {la.get('start')}, at end {la.get('end')}.",
        "",
    ]
    for name, r in res["robots"].items():
        lines.append(f"### {name}")
        lines.append("")
        if "live" in r:
            lv = r["live"]
            some = next(iter(lv.values()))
            lines.append(f"Live: warm-started per-frame solve along the {some['frames']}-frame {name} stream, {some['repeats']} repeats"
                         + (f", {some['pause_ms']:g} ms idle before each timed frame" if some.get("pause_ms") else "")
                         + f"; reference chain {r['reference_chain']}, default chain {r['default_chain']}.")
            lines.append("")
            lines.append("| solver | median ms | p99 ms | median / reference | EE error median mm | evaluations (median) |")
            lines.append("|---|---|---|---|---|---|")
            lines += _live_rows(lv)
            lines.append("")
        if "offline" in r:
            o = r["offline"]
            lines.append(f"Offline: {o['frames']}-frame sequence (the stream formula continued), chunks of {o['chunk']} frames.")
            lines.append("")
            lines.append("| solver | frames/s | x reference | final loss <= reference | EE < 1 mm |")
            lines.append("|---|---|---|---|---|")
            if "reference" in o:
                lines.append(f"| {o['reference']['solver']} (reference loss, reference chain) | {_f(o['reference']['frames_per_s'], 1)} | 1 | - | - |")
            for key in ("multistart", "multistart_sweeps"):
                if key in o:
                    ms = o[key]
                    lines.append(f"| ours {ms['solver']} (reference loss, reference chain) | {_f(ms['frames_per_s'], 0)} | "
                                 f"{_f(ms.get('speedup_vs_reference'), 1)} | {_f(ms.get('frac_loss_le_reference'), 4)} | - |")
            me = o["multistart_exact"]
            lines.append(f"| ours {me['solver']} (exact loss, default chain) | {_f(me['frames_per_s'], 0)} | "
                         f"{_f(me.get('speedup_vs_reference'), 1)} | - | {_f(me['ee_below_1mm'], 4)} |")
            lines.append("")
        if "floor" in r:
            fl = r["floor"]
            paths = fl["paths"]
            bs = list(paths)
            lines.append("FK + loss + gradient, microseconds per configuration:")
            lines.append("")
            lines.append("| path | " + " | ".join(f"B={b}" for b in bs) + " |")
            lines.append("|---|" + "---|" * len(bs))
            for key, label in (("native_us_per_config", "native C kernels"), ("autograd_us_per_config", "torch tensors, autograd")):
                if key in paths[bs[0]]:
                    lines.append(f"| {label} | " + " | ".join(_f(paths[b].get(key), 3) for b in bs) + " |")
            f = fl["floor"]
            lines.append("")
            if "peak_scalar" in f:
                ps, pv = f["peak_scalar"], f["peak_simd"]
                lines.append(
                    f"Floor at B={f['batch']}: {f['ops_per_config']:.0f} arithmetic operations per configuration (torch, autograd; "
                    f"{f['forward_ops_per_config']:.0f} for the loss alone); measured peak "
                    f"{ps['gops_per_s']:.1f} Gop/s scalar, {pv['gops_per_s']:.1f} Gop/s SIMD ({ps['threads']} threads): floor "
                    f"{f['floor_scalar_us_per_config']:.4f} us (scalar), {f['floor_simd_us_per_config']:.4f} us (SIMD). Best path "
                    f"({f['best_path']}) {f['best_us_per_config']:.4f} us = {f['ratio_to_floor_scalar']:.1f}x the scalar floor, "
                    f"{f['ratio_to_floor_simd']:.1f}x the SIMD floor."
                )
            lines.append("")
        if "quality" in r:
            q = r["quality"]
            ws = list(q["workloads"])
            lines.append(f"Quality: fraction of frames whose final loss exceeds the best of {q['best_of']} starts by more than {q['gap']:g} "
                         f"(" + ", ".join(f"{w}: {q['workloads'][w]['frames']} frames" for w in ws) + ").")
            lines.append("")
            lines.append("| solver | loss | " + " | ".join(ws) + " |")
            lines.append("|---|---|" + "---|" * len(ws))
            kinds = [k for k in ("reference", "exact") if k in q["workloads"][ws[0]]]
            for kind in kinds:
                solvers = [s for s in q["workloads"][ws[0]][kind] if s != "best_loss_median"]
                for s in solvers:
                    label = "reference SLSQP" if s == "reference_slsqp" else f"ours multi-start L-BFGS K={s[1:]}"
                    vals = [_f(q["workloads"][w][kind].get(s, {}).get("frac_local_min"), 4) for w in ws]
                    lines.append(f"| {label} | {kind} | " + " | ".join(vals) + " |")
            lines.append("")
    if res.get("targets"):
        lines.append("### Targets")
        lines.append("")
        lines.append("| robot | target | measured | limit | met |")
        lines.append("|---|---|---|---|---|")
        for t in res["targets"]:
            lines.append(f"| {t['robot']} | {t['target']} | {_f(t['value'], 4)} | {_f(t['limit'])} | {_f(t['met'])} |")
        lines.append("")
    return "\n".join(lines)
