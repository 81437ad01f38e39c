"""Our torch FK against pytorch-kinematics' FK, float64 on the CPU: forward alone, and forward +
autograd backward, for every link on the path (``python bench/pk_fk.py``).

The measured reason the library keeps its own chain product as its one torch FK (the
``ocra_torch.model.kinematics`` docstring quotes the numbers). Best of ``--repeats`` runs, one thread.
"""

from __future__ import annotations

import argparse
import logging
import time

import torch


def _best_us(fn, repeats: int) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def compare(name: str, batch_sizes: list[int], repeats: int) -> list[dict]:
    """Per batch size: microseconds per call of each FK, forward and forward + backward."""
    import pytorch_kinematics as pk

    from ocra_torch.robots import load_config, load_robot

    logging.disable(logging.WARNING)  # pytorch-kinematics' parser warns on every unknown URDF tag
    model, _ = load_robot(name, dtype=torch.float64)
    chain = pk.build_serial_chain_from_urdf(load_config(name).urdf_path().read_bytes(), end_link_name=model.ee_link)
    chain = chain.to(dtype=torch.float64)
    rows = []
    for B in batch_sizes:
        q = model.random_q(B, torch.Generator().manual_seed(0))
        theta = torch.as_tensor(model.path_joint_values_np(q.numpy()))

        def ours_grad():
            qq = q.clone().requires_grad_(True)
            fk = model.fk(qq)
            (fk.p_root_chain.sum() + fk.R_root_ee.sum()).backward()

        def pk_grad():
            tt = theta.clone().requires_grad_(True)
            poses = chain.forward_kinematics(tt, end_only=False)
            sum(p.get_matrix().sum() for p in poses.values()).backward()

        rows.append({
            "robot": name, "batch": B,
            "ours_fk_us": _best_us(lambda: model.fk(q), repeats),
            "pk_fk_us": _best_us(lambda: chain.forward_kinematics(theta, end_only=False), repeats),
            "ours_fk_grad_us": _best_us(ours_grad, repeats),
            "pk_fk_grad_us": _best_us(pk_grad, repeats),
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="rx200,panda")
    p.add_argument("--batch-sizes", default="1,1024,8192")
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print("robot  batch  FK us (ours / pk)  FK+grad us (ours / pk)  pk slower by (FK+grad)")
    for name in args.robots.split(","):
        for r in compare(name, [int(b) for b in args.batch_sizes.split(",")], args.repeats):
            print(f"{r['robot']:6} {r['batch']:6d}  {r['ours_fk_us']:9.1f} / {r['pk_fk_us']:9.1f}  "
                  f"{r['ours_fk_grad_us']:10.1f} / {r['pk_fk_grad_us']:10.1f}  {r['pk_fk_grad_us'] / r['ours_fk_grad_us']:.2f}x")


if __name__ == "__main__":
    main()
