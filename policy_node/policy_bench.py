"""Performance figures of the policy core, each next to the reference it is judged against.

`bench_figures()` returns a JSON-able dict (wired into `grasp_cell bench`); `python -m policy_node.policy_bench`
prints it. Figures are medians over `repeats` runs after warm-up, on a synthetic 224 x 224 tabletop with
8 objects, the default agent (16 rotations, `tail` replay with batch 8), on
`threads` torch threads; the 'small' network (the trunk once per rotation, full width) is measured in the
same run as the reference beside the decision and the update, and every CPU preset's fp32 decision with its
GMAC (`decision_ms_by_network`).
Run: `.venv/bin/python -m policy_node.policy_bench` (or `grasp_cell bench`).
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

from cell_contract.allocator import keep_freed_memory

from .agent import AgentConfig, DQNAgent, Transition, resolve_threads
from .network import NETWORK_PRESETS
from .network_factory import decision_macs
from .state import Observation, encode_state

DECISION_TARGET_MS = 30.0  # full decision (both primitives, all rotations, arg-max) on 2 threads
UPDATE_TARGET_MS = 60.0  # online step + replayed minibatch on the cell's one learn thread (the speed work's target; 100 before)
REFERENCE_NETWORK = "small"  # the trunk once per rotation at full width: the default before the narrow network
CPU_NETWORKS = ("shared", "narrow", "separable", "small")  # each measured in the same run, fp32
REFERENCE_DECISION_S = 30.0  # VPG's four DenseNet-121 trunks over 16 rotations, measured on 2 CPU cores
ATTEMPT_BUDGET_MS = 1000.0 / 1.7  # >= 1.7 attempts/s end to end, so all policy work per attempt fits
EXPERIENCE_BUDGET_BYTES = 100_000  # <= 100 KB per stored experience


def synthetic_tabletop(seed: int, size: int = 224, objects: int = 8) -> Observation:
    """A rendered-looking heightmap: shaded table, `objects` coloured boxes and discs 2-6 cm across."""
    rng = np.random.default_rng(seed)
    rr, cc = np.mgrid[0:size, 0:size]
    shade = (0.9 + 0.1 * np.sin(rr / 37.0) * np.cos(cc / 53.0))[..., None]
    color = np.array([150.0, 140.0, 125.0]) * shade
    depth = np.full((size, size), 1e-4, np.float32)
    for k in range(objects):
        r, c = rng.integers(25, size - 25, 2)
        half = int(rng.integers(5, 15))  # 1-3 cm half-size at 2 mm cells
        inside = ((rr - r) ** 2 + (cc - c) ** 2 < half ** 2) if k % 2 else (
            (np.abs(rr - r) < half) & (np.abs(cc - c) < int(rng.integers(5, 15))))
        color[inside] = rng.integers(30, 255, 3)
        depth[inside] = rng.uniform(0.02, 0.06)
    return Observation(np.clip(color, 0, 255).astype(np.uint8), depth)


def _median_ms(samples) -> dict:
    samples = sorted(samples)
    return {"value": round(statistics.median(samples), 2), "min": round(samples[0], 2),
            "p90": round(samples[int(0.9 * (len(samples) - 1))], 2), "unit": "ms"}


def _fp32_decisions(network: str, device: str, repeats: int, scenes, threads: int) -> list[float]:
    """fp32 decisions on `threads` torch threads (named, not read from torch: an update timed before leaves torch
    on its own learn threads)."""
    agent = DQNAgent(AgentConfig(network=network, device=device, precision="fp32", seed=0, threads=threads),
                     eval_mode=True)
    for k in range(3):
        agent.decide(scenes[k])
    return [agent.decide(scenes[k % len(scenes)]).decision_ms for k in range(repeats)]


def _automatic_thread_decisions(network: str, device: str, precision: str, repeats: int, scenes) -> tuple[list[float], dict]:
    """Decisions as the cell makes them by default (threads 0: ThreadChooser), after it has timed both counts."""
    agent = DQNAgent(AgentConfig(network=network, device=device, precision=precision, seed=0), eval_mode=True)
    for k in range(4):
        agent.decide(scenes[k % len(scenes)])
    times = [agent.decide(scenes[k % len(scenes)]).decision_ms for k in range(repeats)]
    chooser = agent.thread_chooser
    return times, ({str(t): round(ms, 1) for t, ms in chooser.median_ms().items()} if chooser else {})


def _grasp_only_decisions(network: str, device: str, precision: str, threads: int, repeats: int, scenes) -> list[float]:
    agent = DQNAgent(AgentConfig(network=network, device=device, precision=precision, seed=0, threads=threads,
                                 grasp_only=True), eval_mode=True)
    for k in range(3):
        agent.decide(scenes[k])
    return [agent.decide(scenes[k % len(scenes)]).decision_ms for k in range(repeats)]


def _updates_on(threads: int, network: str, device: str, precision: str, repeats: int, scenes) -> list[float]:
    agent = DQNAgent(AgentConfig(network=network, device=device, precision=precision, seed=0, learn_threads=threads))
    times = []
    for k in range(repeats + 3):
        s, s_next = scenes[k % len(scenes)], scenes[(k + 1) % len(scenes)]
        d = agent.decide(s)
        stats = agent.learn(Transition(s, d, float(k % 2), bool(k % 2), s_next, d.max_q))
        if k >= 3:
            times.append(stats.update_ms)
    return times


def allocator_decisions(keep: bool, repeats: int, threads: int = 2, network: str = AgentConfig.network) -> dict:
    """`repeats` fp32 decisions of a fresh agent in this process, after 5 of warm-up, with freed memory kept
    (`keep`, as the nodes run) or glibc's own setting: their ms and minor page faults per decision."""
    if keep:
        keep_freed_memory()
    torch.set_num_threads(threads)
    scenes = [synthetic_tabletop(seed) for seed in range(8)]
    agent = DQNAgent(AgentConfig(network=network, precision="fp32", seed=0, threads=threads), eval_mode=True)
    for k in range(5):
        agent.decide(scenes[k])
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    times = [agent.decide(scenes[k % len(scenes)]).decision_ms for k in range(repeats)]
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    return {"decision_ms": times, "page_faults_per_decision": faults / repeats}


def _decisions_by_allocator(repeats: int, threads: int, network: str, rounds: int = 2) -> tuple[list[float], ...]:
    """allocator_decisions in child processes (an allocator setting is the whole process's), kept and glibc's
    alternated `rounds` times so that load on the machine moves both alike: (kept ms, glibc ms, kept faults per
    decision, glibc faults per decision)."""
    kept, glibc, kept_faults, glibc_faults = [], [], [], []
    for _ in range(rounds):
        for keep, times, faults in ((True, kept, kept_faults), (False, glibc, glibc_faults)):
            command = [sys.executable, "-m", "policy_node.policy_bench", "--allocator-child", "kept" if keep else "glibc",
                       "--repeats", str(repeats), "--threads", str(threads), "--network", network]
            child = json.loads(subprocess.run(command, check=True, capture_output=True, text=True, timeout=600).stdout)
            times += child["decision_ms"]
            faults.append(child["page_faults_per_decision"])
    return kept, glibc, kept_faults, glibc_faults


@functools.cache
def _gmac(network: str, grid=(224, 224)) -> float:
    """A decision's GMAC, counted once per network (a counted pass costs as much as a timed one)."""
    return round(decision_macs(DQNAgent(AgentConfig(network=network, device="cpu")).net, grid) / 1e9, 3)


def bench_figures(repeats: int = 20, threads: int = 2, device: str = "cpu", network: str = AgentConfig.network,
                  precision: str = "auto", allocator_rounds: int = 2) -> dict:
    """Decision ms, update ms and bytes per experience of the policy core, with their references.

    `precision` 'auto' uses bf16 convolutions where the CPU has native bf16 (see precision.resolve_precision);
    the fp32 decision time is then reported as well.
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    keep_freed_memory()  # as every node runs (cell_contract.allocator); the reference below times without it
    try:
        agent = DQNAgent(AgentConfig(network=network, device=device, precision=precision, seed=0,
                                     threads=threads, learn_threads=threads))
        scenes = [synthetic_tabletop(seed) for seed in range(8)]
        for k in range(3):  # warm-up (allocator, oneDNN kernels) and a few experiences to replay
            d = agent.decide(scenes[k])
            agent.learn(Transition(scenes[k], d, 1.0, True, scenes[k + 1], d.max_q))

        decision, update, online = [], [], []
        for k in range(repeats):
            s, s_next = scenes[k % 8], scenes[(k + 1) % 8]
            d = agent.decide(s)
            decision.append(d.decision_ms)
            stats = agent.learn(Transition(s, d, float(k % 2), bool(k % 2), s_next, d.max_q))
            update.append(stats.update_ms)
            start = time.perf_counter()  # the online (executed-pixel) step alone, for the split
            agent._gradient_step([s], [d.primitive_index], [d.rotation], [d.row], [d.col], [0.0])
            online.append((time.perf_counter() - start) * 1e3)
        kept, glibc, kept_faults, glibc_faults = _decisions_by_allocator(max(6, repeats // 2), threads, network,
                                                                      allocator_rounds)
        sizes = [encode_state(s).nbytes for s in scenes]
        fp32 = _fp32_decisions(network, device, max(5, repeats // 2), scenes, threads) if agent.compute_dtype is not None else None
        automatic, automatic_medians = _automatic_thread_decisions(network, device, precision, max(6, repeats // 2), scenes)
        grasp_only = _grasp_only_decisions(network, device, precision, threads, max(5, repeats // 2), scenes)
        cell_threads = resolve_threads(0, 0)[1]
        cell_updates = (_updates_on(cell_threads, network, device, precision, max(5, repeats // 2), scenes)
                        if cell_threads != threads else None)
        # every CPU preset by the same procedure (fp32 decisions back to back); the reference is one of them
        by_network = {name: _fp32_decisions(name, device, max(5, repeats // 2), scenes, threads) for name in CPU_NETWORKS}
        reference_decisions = by_network[REFERENCE_NETWORK]
        reference_updates = _updates_on(cell_threads, REFERENCE_NETWORK, device, "fp32", max(5, repeats // 2), scenes)
    finally:
        torch.set_num_threads(previous_threads)

    cfg = agent.config
    dec = _median_ms(decision)
    dec.update(reference=DECISION_TARGET_MS, comparison="<=", ok=dec["value"] <= DECISION_TARGET_MS,
               reference_name="target: one full decision (2 primitives x 16 rotations x 224 x 224, arg-max) "
                              f"<= {DECISION_TARGET_MS:.0f} ms on 2 CPU threads",
               speedup_vs_reference_network=round(REFERENCE_DECISION_S * 1e3 / dec["value"], 1),
               reference_network_s=REFERENCE_DECISION_S)
    upd = _median_ms(update)
    upd.update(reference=round(ATTEMPT_BUDGET_MS, 1), comparison="<=", ok=upd["value"] + dec["value"] <= ATTEMPT_BUDGET_MS,
               reference_name=">= 1.7 attempts/s end to end = 588 ms per attempt for everything; "
                              "decision + update must fit (ok compares their sum)",
               includes=f"online step on the executed pixel (+ its grasp symmetric) + replay of {cfg.batch_size} "
                        f"({cfg.replay}) + storing the experience")
    onl = _median_ms(online)
    onl.update(reference=None, reference_name="part of update_ms: the executed-pixel step alone")
    size = {"value": int(np.median(sizes)), "max": int(max(sizes)), "unit": "bytes", "reference": EXPERIENCE_BUDGET_BYTES,
            "comparison": "<=", "ok": max(sizes) <= EXPERIENCE_BUDGET_BYTES,
            "reference_name": "<= 100 KB per experience (compressed heightmaps; s' shared with the next s)"}
    gmac, reference_gmac = _gmac(network), _gmac(REFERENCE_NETWORK)
    dec.update(gmac=gmac)
    figures = {"decision_ms": dec,
               "decision_gmac": {"value": gmac, "unit": "GMAC", "reference": reference_gmac,
                                 "ratio_to_reference": round(reference_gmac / gmac, 2),
                                 "reference_name": f"the {REFERENCE_NETWORK!r} network's decision (the trunk once per "
                                                   "rotation); convolutions only (network_factory.decision_macs)"}}
    ref_dec = _median_ms(reference_decisions)
    same_procedure = _median_ms(by_network[network])["value"] if network in by_network else None
    ref_dec.update(gmac=reference_gmac, reference=dec["value"], comparison=">=",
                   speedup_of_the_network=round(ref_dec["value"] / same_procedure, 2) if same_procedure else None,
                   reference_name=f"the {REFERENCE_NETWORK!r} network's fp32 decision on the same {threads} threads, "
                                  "in the same run (reference = decision_ms; speedup_of_the_network compares both "
                                  "timed by the same procedure, decision_ms_by_network)")
    figures["decision_ms_reference_network"] = ref_dec
    figures["decision_ms_by_network"] = {
        name: dict(_median_ms(times), gmac=_gmac(name), threads=threads, precision="fp32")
        for name, times in by_network.items()}
    if fp32 is not None:
        dec32 = _median_ms(fp32)
        dec32.update(reference=DECISION_TARGET_MS, comparison="<=", ok=dec32["value"] <= DECISION_TARGET_MS,
                     reference_name="the same decision with precision=fp32 (no bf16 autocast)")
        figures["decision_ms_fp32"] = dec32
    auto = _median_ms(automatic)
    auto.update(reference=DECISION_TARGET_MS, comparison="<=", ok=auto["value"] <= DECISION_TARGET_MS,
                median_ms_by_threads=automatic_medians,
                reference_name="the decision as the cell makes it (threads 0: the faster of every core and one)")
    figures["decision_ms_automatic_threads"] = auto
    only = _median_ms(grasp_only)
    only.update(reference=DECISION_TARGET_MS, comparison="<=", ok=only["value"] <= DECISION_TARGET_MS,
                reference_name=f"the same decision for a grasp_only agent (no push head computed), {threads} threads")
    figures["decision_ms_grasp_only"] = only
    by_allocator = _median_ms(kept)
    glibc_ms = _median_ms(glibc)
    by_allocator.update(reference=glibc_ms["value"], comparison="<=", ok=by_allocator["value"] <= glibc_ms["value"],
                        speedup=round(glibc_ms["value"] / by_allocator["value"], 2),
                        page_faults_per_decision=round(statistics.median(kept_faults), 1),
                        reference_page_faults_per_decision=round(statistics.median(glibc_faults), 1),
                        reference_name="the same fp32 decisions with glibc's own allocator setting (a fresh mapping "
                                       "for each large block, handed back on free), each setting in its own child "
                                       f"process, alternated {allocator_rounds} times (cell_contract.allocator)")
    figures["decision_ms_kept_memory"] = by_allocator
    figures["decision_ms_glibc_allocator"] = glibc_ms
    figures["update_ms"] = upd
    if cell_updates is not None:
        cell = _median_ms(cell_updates)
        cell.update(reference=UPDATE_TARGET_MS, comparison="<=", ok=cell["value"] <= UPDATE_TARGET_MS,
                    learn_threads=cell_threads,
                    reference_name=f"target <= {UPDATE_TARGET_MS:.0f} ms for update_ms on the cell's default "
                                   f"learn_threads ({cell_threads}: every core but one, since updates overlap the "
                                   "sim's next primitive)")
        figures["update_ms_cell_threads"] = cell
    ref_upd = _median_ms(reference_updates)
    ref_upd.update(learn_threads=cell_threads, reference_name=f"the {REFERENCE_NETWORK!r} network's fp32 update on "
                                                              f"{cell_threads} thread(s), in the same run")
    figures["update_ms_reference_network"] = ref_upd
    return {
        **figures,
        "online_update_ms": onl,
        "replay_bytes_per_experience": size,
        "setup": {"threads": threads, "device": str(agent.device), "network": network, "rotations": cfg.num_rotations,
                  "precision": "bf16" if agent.compute_dtype is torch.bfloat16 else "fp32",
                  "heightmap": [224, 224], "repeats": repeats, "replay": cfg.replay, "batch_size": cfg.batch_size,
                  "parameters": sum(p.numel() for p in agent.net.parameters()), "torch": str(torch.__version__),
                  "cpu": platform.processor() or platform.machine()},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--network", default=AgentConfig.network, choices=NETWORK_PRESETS)
    parser.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"))
    parser.add_argument("--allocator-child", choices=("kept", "glibc"),
                        help="only time fp32 decisions with that allocator setting and print them (the bench's child)")
    args = parser.parse_args(argv)
    if args.allocator_child:
        print(json.dumps(allocator_decisions(args.allocator_child == "kept", args.repeats, args.threads, args.network)))
        return 0
    print(json.dumps(bench_figures(args.repeats, args.threads, args.device, args.network, args.precision), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
