"""Timing of realtime bus runs (prints figures; not a test).

Default: side by side in one run, on the host-local bus (or -i/-c):
  1. the host's stall floor: how much a pinned busy loop with nothing of ours running is descheduled;
  2. the reference minimal two-process 5 kHz loop (a yardstick, not a product path): a plant that
     sends an 8-byte frame per tick and a driver that answers it, both blocking in ``recv`` with a
     timeout, nothing else (and the same two busy-polling, pinned, as the bench's children are): how
     many ticks miss their deadline (answer not received before the next tick began) and the latency;
  3. ``--runs`` (default 5) realtime ``bench run`` of step and of sine (``--duration`` 3 s each):
     median deadline_miss_pct, latency p50/p99, bench CPU, verdicts; with ``--compare-sequencers``
     interleaved with runs in which the bench sends the setpoints and records (``sequencer="bench"``);
  4. lockstep ticks per second of step and sine (up to 3 runs each, the rig recording as by default
     interleaved with the bench streaming and recording), beside the floor: the minimal two-process
     lockstep ping-pong on the same bus (blocking ``recv``), without and with a third node receiving
     every frame.

The parts live in ``benchmarks/realtime/`` (reference loops, endurance and memory, per-tick costs).

    python benchmarks/bench_realtime.py [--runs 5] [--duration 3] [--compare-sequencers] [-i IF -c CH]
    python benchmarks/bench_realtime.py --discrimination [--n 10]   # PASS/FAIL/INVALID per profile
    python benchmarks/bench_realtime.py --soak 600                   # RSS, misses per minute, stalls
    python benchmarks/bench_realtime.py --lockstep                   # lockstep rate beside its floor
    python benchmarks/bench_realtime.py --costs                      # CPU per tick of each process's work
    python benchmarks/bench_realtime.py --memory [--memory-runs offline:10,offline:600,lockstep:10,lockstep:120]
        # max RSS of the bench process, short vs long runs side by side, and how long finishing took
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from bench.profiles import list_profiles, load_profile
from realtime.common import SHIPPED, run_profile, stamp
from realtime.costs import costs
from realtime.endurance import memory, soak
from realtime.reference import host_floor, reference_lockstep, reference_loop


def lockstep_figures(args, tmp: Path) -> None:
    """The bench's lockstep rate beside the floor that bounds it, measured one after the other."""
    for listener in (False, True):
        rate = reference_lockstep(interface=args.interface, channel=args.channel, listener=listener)
        print(f"reference lockstep ping-pong ({'with' if listener else 'without'} a third node receiving "
              f"every frame): {rate:.0f} ticks/s")
    n = max(1, min(args.runs, 3))
    for name in ("step", "sine"):
        rates: dict[str, list[float]] = {"rig": [], "bench": []}
        verdicts: set[str] = set()
        for i in range(n):  # interleaved: the rig records (default) / the bench streams and records
            for seq, r in rates.items():
                o = run_profile(name, [], tmp / f"lockstep-{name}-{seq}-{i}.mcap", args.interface, args.channel,
                         mode="lockstep", sequencer=seq)
                r.append(o.timing.get("achieved_rate_hz", float("nan")))
                verdicts.add(str(o.verdict))
        for seq, r in rates.items():
            who = "the rig records (default)" if seq == "rig" else "the bench streams and records"
            print(f"lockstep {name}, {who}: median {statistics.median(r):.0f} ticks/s "
                  f"(range {min(r):.0f}-{max(r):.0f}, x{n}; verdicts {sorted(verdicts)})")




def side_by_side(args, tmp: Path) -> None:
    print(f"# {stamp()}; host {os.uname().nodename} {os.cpu_count()} CPUs")
    for cpu, lost, g200, mx in host_floor():
        print(f"floor cpu{cpu}: pinned busy loop descheduled {lost:.2f} % of the time, "
              f"{g200:.1f} gaps > 200 us per s, longest {mx * 1e3:.2f} ms")
    for spin in (False, True):
        miss, p50, p99 = reference_loop(args.duration, interface=args.interface, channel=args.channel, spin=spin)
        print(f"reference two-process loop ({'busy-polling, pinned' if spin else 'blocking recv'}): "
              f"deadline_miss_pct {miss:.2f}, latency p50 {p50:.0f} us, p99 {p99:.0f} us")
    sequencers = ("rig", "bench") if args.compare_sequencers else ("rig",)
    for name in ("step", "sine"):
        rows: dict[str, list] = {q: [] for q in sequencers}
        for i in range(args.runs):  # interleaved, so that both see the same host
            for seq in sequencers:
                o = run_profile(name, [f"duration_s={args.duration}"], tmp / f"{name}-{seq}-{i}.mcap", args.interface,
                         args.channel, sequencer=seq)
                m = o.report.metrics if o.report else {}
                rows[seq].append((m.get("deadline_miss_pct", float("nan")), m.get("latency_p50_us"),
                                  m.get("latency_p99_us"), m.get("host_stalls"), o.verdict,
                                  o.timing.get("bench_cpu_pct")))
        for seq, rs in rows.items():
            med = statistics.median(r[0] for r in rs)
            print(f"bench run {name} (setpoints and recording by the {seq}) x{args.runs} ({args.duration:g} s): "
                  f"median deadline_miss_pct {med:.2f}; "
                  + "; ".join(f"{r[0]:.2f} % p50 {r[1] or float('nan'):.0f} p99 {r[2] or float('nan'):.0f} us "
                              f"stalls {r[3]} bench CPU {r[5] or float('nan'):.1f} % {r[4]}" for r in rs))
    lockstep_figures(args, tmp)
    print(f"# loadavg after {open('/proc/loadavg').read().split()[:3]}")


def discrimination(args, tmp: Path) -> None:
    print(f"# {stamp()}; {args.n} realtime runs each")
    print(f"{'profile':14s} {'controller':12s} PASS FAIL INVALID ABORTED")
    for name in args.profiles.split(","):
        eps = load_profile(name).controller.eps_inv
        for label, over in (("shipped", []), ("1/eps halved", [f"controller.eps_inv={eps / 2!r}"])):
            counts = dict.fromkeys(("PASS", "FAIL", "INVALID", "ABORTED"), 0)
            why: list[str] = []
            broke: dict[str, int] = {}  # INVALID: which budget line (or the watchdog), by the worst stall's process
            for i in range(args.n):
                path = tmp / f"d-{name}-{label[0]}-{i}.mcap"
                o = run_profile(name, over, path, args.interface, args.channel)
                counts[o.verdict] += 1
                if o.verdict == "ABORTED":  # kept, with its reason: an abort is never the host's doing
                    why.append(f"  ABORTED {path}: {o.aborted}")
                else:
                    path.unlink(missing_ok=True)
                if o.verdict == "INVALID":
                    for key in _invalid_causes(o):
                        broke[key] = broke.get(key, 0) + 1
                    if o.report is not None and not o.aborted:  # what its limits said, for the record only
                        key = "limits held" if o.report.passed else "limits broken"
                        broke[key] = broke.get(key, 0) + 1
                if o.verdict == "FAIL" and label == "shipped" and o.report is not None:
                    why.append("  FAIL: " + ", ".join(f"{r.limit.metric} {r.value:.4g} ({r.limit})"
                                                     for r in o.report.results if not r.passed))
            causes = ", ".join(f"{k} {v}" for k, v in sorted(broke.items()))
            print(f"{name:14s} {label:12s} {counts['PASS']:4d} {counts['FAIL']:4d} {counts['INVALID']:7d} "
                  f"{counts['ABORTED']:7d}" + (f"   INVALID by: {causes}" if causes else ""))
            for line in why:
                print(line)


def _invalid_causes(o) -> list[str]:
    """Why a run was INVALID: each budget line it broke (``longest_host_stall_s[plant-emulator]``: the
    worst stall's process), or ``watchdog`` (a driver watchdog the rig's stalls tripped)."""
    if o.report is None or o.aborted:
        return ["watchdog"]
    worst = (o.report.metrics.get("worst_host_stall") or {}).get("process", "?")
    return [f"{r.limit.metric}[{worst}]" for r in o.report.budget if not r.passed] or ["event"]






def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--discrimination", action="store_true")
    ap.add_argument("--compare-sequencers", action="store_true",
                    help="also run each profile with the bench sending the setpoints and recording (the old way)")
    ap.add_argument("--n", type=int, default=10, help="--discrimination: runs per profile and controller")
    ap.add_argument("--profiles", default=",".join(p for p in SHIPPED if p in list_profiles()))
    ap.add_argument("--soak", type=float, default=None, metavar="SECONDS")
    ap.add_argument("--costs", action="store_true", help="CPU per tick of each process's work")
    ap.add_argument("--lockstep", action="store_true", help="lockstep ticks/s beside the ping-pong floor")
    ap.add_argument("--memory", action="store_true", help="max RSS of short vs long runs, side by side")
    ap.add_argument("--memory-runs", default="offline:10,offline:600,lockstep:10,lockstep:120",
                    help="--memory: mode:seconds,... (modes: offline, lockstep, realtime)")
    ap.add_argument("-i", "--interface")
    ap.add_argument("-c", "--channel")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-rt-"))
    if args.costs:
        costs(args)
    elif args.lockstep:
        lockstep_figures(args, tmp)
    elif args.discrimination:
        discrimination(args, tmp)
    elif args.soak:
        soak(args, tmp)
    elif args.memory:
        memory(args, tmp)
    else:
        side_by_side(args, tmp)


if __name__ == "__main__":
    main()
