"""``torch.compile`` for the solvers' pure tensor steps, built once per robot and setting.

A compiled function is specialised to the Python objects its body reads (the robot's constant
tensors, the loss weights): building a new wrapper per solve would compile again each time
(tens of seconds on a CPU). ``compiled_step(owner, key, build)`` keeps one compiled callable per
``(owner, key)``, with the batch axis dynamic so that new batch sizes reuse it. ``owner`` is an
object that lives as long as the constants (the robot's fused chain); the cache entry goes
with it.

On the CPU the compiled code is C++ (a compiler must be present; torch's inductor finds gcc);
on CUDA it is Triton. ``compile_available()`` says whether ``torch.compile`` can run at all.
"""

from __future__ import annotations

import weakref
from typing import Callable, Hashable

import torch

_CACHE: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def compile_available() -> bool:
    return hasattr(torch, "compile")


def compiled_step(owner: object, key: Hashable, build: Callable[[], Callable], compile: bool = True) -> Callable:
    """The compiled form of ``build()`` for ``(owner, key)``, built on first use
    (``compile=False``: ``build()`` itself, uncached; the same code run eagerly, for tests)."""
    if not compile:
        return build()
    per_owner = _CACHE.setdefault(owner, {})
    fn = per_owner.get(key)
    if fn is None:
        fn = torch.compile(build(), dynamic=True, fullgraph=True)
        per_owner[key] = fn
    return fn
