"""Where the time of a mapped env step goes: a per-op device profile of three programs.

    python experiments/benchmarks/profile_mapping.py --batch=1024 --res=128x128        # on the GPU
    python experiments/benchmarks/profile_mapping.py --batch=2 --res=16x16 --steps=2 --scenes=1   # CPU smoke

Programs (random actions, fresh-episode auto-reset, as ``--suite=mapping``):

* ``env``: the environment alone (``wrap_for_training``);
* ``mapped``: the same rollout through :class:`MappingWrapper` (segmenter, M2D, M3D);
* ``map2d``: M2D updates alone on the first frames, threaded through a scan;
* ``fbe``: the mapped rollout with the FBE agent acting (``--agent-option KEY=VALUE``, e.g.
  ``replan_every=4``), on the maps it reads (M2D and labels: ``Agent.reads_cloud``).

Each program's device time is also summed per part, by the source file of each op
(:data:`PARTS`: segmenter, M2D write, M3D fusion and neighbours, frontiers, geodesic, local
policy, the agent's other rules, the env), with the bytes its ops read and write per env step
(:func:`op_traffic`: estimated from the optimised HLO's shapes, an in-place update counted by its
update) and the rate that gives, as a share of the card's peak bandwidth (:data:`PEAK_GBS`): a
part near the peak is bound by memory traffic, one far below it by arithmetic, launches or
atomics.

Each is compiled, timed (median call), then traced for ``--trace-calls`` calls with
``jax.profiler``; the trace is read back with ``jax.profiler.ProfileData`` (no TensorBoard
needed) and the device time is summed per HLO op, printed per env step with the op's
source line from the optimised HLO. The copies of large buffers that XLA inserted are
listed too (a copy of the batch's map is a pass over gigabytes per step).

XLA's command buffers (CUDA graphs) are turned off here so that the kernels of a
``while`` loop show one by one; that may move the total by a few per cent.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import os
import re
import sys
import tempfile

import jax

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)

_INSTRUCTION = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (.*)$")
_CONTAINERS = ("while", "conditional", "call")  # ops whose events span the ops inside them
_COMPUTATION = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) [^=]*\{\s*$")


def op_sources(hlo_text: str) -> dict[str, str]:
    """HLO op name -> 'file:line' of the innermost frame that made it, from an optimised HLO
    text's ``FileNames`` / ``FileLocations`` / ``StackFrames`` tables and ``stack_frame_id``s."""
    tables = {"FileNames": {}, "FileLocations": {}, "StackFrames": {}}
    section = None
    for line in hlo_text.splitlines():
        if line in tables or line == "FunctionNames":
            section = line
            continue
        if not line.strip():
            section = None
        elif section in tables:
            key, _, rest = line.partition(" ")
            tables[section][key] = rest
    files = {k: v.strip('"').rsplit("/", 1)[-1] for k, v in tables["FileNames"].items()}

    def where(frame_id: str) -> str:
        frame = dict(re.findall(r"(\w+)=(\d+)", tables["StackFrames"].get(frame_id, "")))
        loc = dict(re.findall(r"(\w+)=(\d+)", tables["FileLocations"].get(frame.get("file_location_id", ""), "")))
        return f"{files.get(loc.get('file_name_id'), '?')}:{loc.get('line', '?')}"

    def describe(meta: str) -> str:
        frame = re.search(r"stack_frame_id=(\d+)", meta)
        name = re.search(r'op_name="([^"]*)"', meta)
        return (where(frame.group(1)) if frame else "?") + (" " + name.group(1).rsplit("/", 1)[-1] if name else "")

    # A fusion without metadata of its own is named by its fused computation (its root's).
    out, computation_source, calls, computation = {}, {}, {}, None
    for line in hlo_text.splitlines():
        header = _COMPUTATION.match(line)
        if header:
            computation = header.group(1)
            continue
        m = _INSTRUCTION.match(line)
        if not m:
            continue
        name, body = m.group(1), m.group(2)
        meta = re.search(r"metadata=\{([^}]*)\}", body)
        if meta:
            out[name] = describe(meta.group(1))
            if computation and (line.lstrip().startswith("ROOT") or computation not in computation_source):
                computation_source[computation] = out[name]
        called = re.search(r"calls=%?([\w.\-]+)", body)
        if called:
            calls[name] = called.group(1)
    for name, comp in calls.items():
        if name not in out and comp in computation_source:
            out[name] = computation_source[comp]
    return out


def large_copies(hlo_text: str, min_bytes: float) -> list[str]:
    """The ``copy`` instructions of an optimised HLO text that move at least ``min_bytes``."""
    return [line.strip()[:200] for line in hlo_text.splitlines()
            if re.search(r"\b(copy|copy-start)\(", line) and _array_bytes(line.partition("=")[2]) >= min_bytes]


_DTYPE_BYTES = {"u8": 1, "s8": 1, "pred": 1, "bf16": 2, "f16": 2, "u16": 2, "s16": 2, "f32": 4, "s32": 4, "u32": 4,
                "f64": 8, "s64": 8, "u64": 8}
# Source file of an op -> the part of the step it belongs to (anything else: the env).
PARTS = {"segmenter.py": "segmenter", "map2d.py": "M2D write", "projection.py": "M2D write",
         "cloud.py": "M3D fusion and neighbours", "neighbours.py": "M3D fusion and neighbours",
         "frontiers.py": "frontiers", "geodesic.py": "geodesic", "local_policy.py": "local policy",
         "modular.py": "agent's other rules"}


def _array_bytes(shape_text: str) -> int:
    """Bytes of the first array shape (``u8[2,3]``) in ``shape_text``; 0 when none is known."""
    shape = re.search(r"(\w+)\[([\d,]*)\]", shape_text)
    if not shape or shape.group(1) not in _DTYPE_BYTES:
        return 0
    n = 1
    for d in filter(None, shape.group(2).split(",")):
        n *= int(d)
    return n * _DTYPE_BYTES[shape.group(1)]


_OPCODE = re.compile(r"^(?:\([^=]*?\)|\S+)\s+([\w\-]+)\((.*?)\)")
# Ops that read all of each operand, however small their output (reductions, sorts, library calls).
_READS_WHOLE = ("reduce", "reduce-window", "sort", "custom-call", "convolution", "dot", "select-and-scatter")


@dataclasses.dataclass
class _Op:
    opcode: str
    bytes: int                 # of its output (tuples: the first array)
    operands: list
    called: "str | None"
    update: "str | None"       # in place (dynamic-update-slice, scatter): the update operand


def _parse_ops(hlo_text: str):
    """(ops by computation: name -> :class:`_Op`, the root name of each computation)."""
    comps, roots, computation = {}, {}, None
    for line in hlo_text.splitlines():
        header = _COMPUTATION.match(line)
        if header:
            computation = header.group(1)
            comps[computation] = {}
            continue
        m = _INSTRUCTION.match(line)
        if not m or computation is None:
            continue
        name, body = m.group(1), m.group(2)
        op = _OPCODE.match(body)
        opcode, args = (op.group(1), op.group(2)) if op else ("?", "")
        operands = re.findall(r"%([\w.\-]+)", args)
        update = None
        if opcode == "dynamic-update-slice" and len(operands) > 1:
            update = operands[1]
        elif opcode == "scatter" and len(operands) > 2:
            update = operands[2]
        called = re.search(r"calls=%?([\w.\-]+)", body)
        comps[computation][name] = _Op(opcode, _array_bytes(body), operands, called.group(1) if called else None,
                                       update)
        if line.lstrip().startswith("ROOT"):
            roots[computation] = name
    return comps, roots


def op_traffic(hlo_text: str) -> dict[str, tuple[int, int]]:
    """HLO op name -> (bytes read, bytes written), estimated from the optimised HLO's shapes.

    Written: the op's output, except where it, or the root of the fusion it calls, updates a
    buffer in place (``dynamic-update-slice``, ``scatter``): then the update's bytes. Read: each
    operand's bytes, capped at the output's (a slice, gather or elementwise op reads no more than
    it makes), whole for reductions, sorts and library calls; the buffer updated in place is not
    counted. An estimate: a fusion's inner slices and broadcasts are not followed."""
    comps, roots = _parse_ops(hlo_text)
    ops = {name: op for ops in comps.values() for name, op in ops.items()}

    def root_of(op):
        if op.called and op.called in roots:
            return comps[op.called][roots[op.called]]
        return op

    out = {}
    for ops_of in comps.values():
        for name, op in ops_of.items():
            root = root_of(op)
            written = op.bytes
            aliased = None
            if root.update is not None:
                inner = comps.get(op.called, ops_of)
                written = inner[root.update].bytes if root.update in inner else ops.get(root.update, op).bytes
                aliased = op.bytes
            read = 0
            for arg in op.operands:
                size = ops[arg].bytes if arg in ops else 0
                if aliased is not None and size == aliased:
                    aliased = None  # the updated buffer: aliased with the output, not read whole
                    continue
                read += size if root.opcode in _READS_WHOLE or op.opcode in _READS_WHOLE else min(size, op.bytes)
            out[name] = (read, written)
    return out


def op_output_bytes(hlo_text: str) -> dict[str, int]:
    """HLO op name -> bytes it writes (:func:`op_traffic`)."""
    return {name: written for name, (_, written) in op_traffic(hlo_text).items()}


# Peak memory bandwidth (GB/s) of the cards we measure on, by ``device_kind``.
PEAK_GBS = {"NVIDIA H100 80GB HBM3": 3350.0, "NVIDIA H200": 4800.0}


def part_of(source: str) -> str:
    """The :data:`PARTS` entry of an op's 'file:line' source, else 'env and the rest'."""
    return PARTS.get(source.split(":", 1)[0], "env and the rest")


def device_op_times(trace_dir: str, counts: "collections.Counter | None" = None) -> dict[str, float]:
    """Nanoseconds per HLO op summed over a ``jax.profiler`` trace's device events (GPU: the
    'XLA Ops' line, else the streams' kernels by their ``hlo_op``; CPU: the thunks); ``counts``,
    if given, receives each op's number of events. Loops and calls are left out: their time is
    that of the ops inside them."""
    from jax.profiler import ProfileData

    (path,) = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)
    totals = collections.Counter()
    for plane in ProfileData.from_file(path).planes:
        lines = list(plane.lines)
        if plane.name.startswith("/device:"):
            ops = [ln for ln in lines if ln.name == "XLA Ops"] or [ln for ln in lines if ln.name.startswith("Stream")]
        elif plane.name == "/host:CPU" and jax.default_backend() == "cpu":
            ops = [ln for ln in lines if ln.name.startswith("tf_XLA")]
        else:
            continue
        for line in ops:
            for ev in line.events:
                stats = dict(ev.stats)
                op = str(stats.get("hlo_op", ev.name))
                if ("hlo_op" in stats or line.name == "XLA Ops") and not op.startswith(_CONTAINERS):
                    totals[op] += ev.duration_ns
                    if counts is not None:
                        counts[op] += 1
    return dict(totals)


def profile(name: str, jitted, args, *, steps: int, thread: bool, trace_calls: int, top: int, out_dir: str) -> float:
    """Times and traces one program (``steps`` env steps per call); prints its top ops per env
    step and writes its optimised HLO to ``out_dir``. Returns the timed us per env step."""
    t = bench_common.time_steps(jitted, *args, steps=steps, min_reps=3, thread=thread)
    if thread:
        args = (t.state,) + tuple(args[1:])
    hlo = t.compiled.as_text()
    with open(os.path.join(out_dir, f"{name}.hlo.txt"), "w") as f:
        f.write(hlo)
    trace_dir = tempfile.mkdtemp(prefix=f"trace_{name}_")
    with jax.profiler.trace(trace_dir):
        for _ in range(trace_calls):
            outs = jax.block_until_ready(t.compiled(*args))
            if thread:
                args = (outs,) + tuple(args[1:])
    launches = collections.Counter()
    times = device_op_times(trace_dir, launches)
    total_ns = max(sum(times.values()), 1)
    per_step_us = 1e6 * t.seconds / steps
    print(f"\n## {name}: {per_step_us:.2f} us per env step timed ({t.steps_per_s:,.0f} steps/s, compile "
          f"{t.compile_s:.1f} s); device ops traced {total_ns / 1e3 / trace_calls / steps:.2f} us per env step",
          flush=True)
    sources = op_sources(hlo)
    print(f"{'us/step':>9} {'share':>6}  op  (source)")
    for op, ns in sorted(times.items(), key=lambda kv: -kv[1])[:top]:
        print(f"{ns / 1e3 / trace_calls / steps:9.3f} {100 * ns / total_ns:5.1f}%  {op[:48]}  ({sources.get(op, '?')})")
    for line in large_copies(hlo, 64e6):
        print(f"  large copy: {line}")
    traffic = op_traffic(hlo)
    parts_ns, parts_read, parts_written = collections.Counter(), collections.Counter(), collections.Counter()
    for op, ns in times.items():
        part = part_of(sources.get(op, "?"))
        read, written = traffic.get(op, (0, 0))
        parts_ns[part] += ns
        parts_read[part] += read * launches[op]
        parts_written[part] += written * launches[op]
    peak = PEAK_GBS.get(jax.devices()[0].device_kind)
    print(f"# {name} by part: {'us/step':>9} {'share':>6} {'read/step':>13} {'written/step':>13} {'GB/s':>8}"
          + (f" {'of peak':>7}" if peak else ""))
    for part, ns in sorted(parts_ns.items(), key=lambda kv: -kv[1]):
        read, written = parts_read[part] / trace_calls / steps, parts_written[part] / trace_calls / steps
        rate = (parts_read[part] + parts_written[part]) / max(ns, 1)
        print(f"#   {part:28s} {ns / 1e3 / trace_calls / steps:9.3f} {100 * ns / total_ns:5.1f}% "
              f"{read:11,.0f} B {written:11,.0f} B {rate:8.1f}" + (f" {100 * rate / peak:6.1f}%" if peak else ""),
              flush=True)
    return per_step_us


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--res", default="128x128")
    p.add_argument("--steps", type=int, default=8, help="env steps per timed call")
    p.add_argument("--scenes", type=int, default=5)
    p.add_argument("--map-size", type=int, default=None)
    p.add_argument("--segmenter", default="noisy")
    p.add_argument("--programs", default="env,mapped,map2d,fbe")
    p.add_argument("--agent-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the fbe program's agent (a Python literal value); repeatable")
    p.add_argument("--trace-calls", type=int, default=2)
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", default=os.environ.get("OUT", "."), help="folder for the optimised HLO texts")
    args = p.parse_args(argv)
    # Read when the backend starts (the first device use, below).
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_gpu_enable_command_buffer=").strip()

    from brax.envs.wrappers.training import VmapWrapper

    from ecl_jax.mapping import map2d as map2d_lib
    from ecl_jax.mapping.config import MapConfig
    from ecl_jax.mapping.wrapper import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.sim.wrappers import AutoResetWrapper, wrap_for_training

    h, w = (int(v) for v in args.res.lower().split("x"))
    batch, steps = args.batch, args.steps
    env = bench_common.make_env(args.scenes, (h, w))
    map_cfg = MapConfig() if args.map_size is None else MapConfig(size=args.map_size)
    seg = make_segmenter(args.segmenter)
    mapper = MappingWrapper(AutoResetWrapper(env), seg, map_cfg)
    keys = bench_common.batch_keys(batch)
    programs = args.programs.split(",")
    print(f"# device {jax.devices()[0].device_kind}; batch {batch}, {h}x{w}, {steps} steps per call; "
          f"map {map_cfg.size}^2 x {map_cfg.num_channels}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    common = dict(steps=batch * steps, trace_calls=args.trace_calls, top=args.top, out_dir=args.out)
    us = {}
    plain = wrap_for_training(env)
    state = jax.jit(plain.reset)(keys)
    obs = state.obs
    if "env" in programs:
        us["env"] = profile("env", bench_common.make_rollout(plain.step, batch, steps), (state, jax.random.PRNGKey(1)),
                            thread=False, **common)
    del state
    mapped = VmapWrapper(mapper)
    if "mapped" in programs:
        mstate = jax.jit(mapped.reset)(keys)
        us["mapped"] = profile("mapped", bench_common.make_rollout(mapped.step, batch, steps, donate=True),
                               (mstate, jax.random.PRNGKey(1)), thread=True, **common)
        del mstate
    if "map2d" in programs:
        probs = jax.jit(jax.vmap(seg))(obs, jax.random.split(jax.random.PRNGKey(4), batch))
        m2 = jax.jit(jax.vmap(lambda _: map2d_lib.init_map2d(map_cfg)))(jax.numpy.arange(batch))
        us["map2d"] = profile("map2d", bench_common.map2d_updates(obs, env.camera, map_cfg, steps), (m2, probs),
                              thread=True, **common)
    if "fbe" in programs:
        import ast

        import ecl_jax.agents.modular  # noqa: F401  (registers fbe)
        from ecl_jax.agents import get_agent
        from ecl_jax.sim.evaluate import agent_view

        options = {k: ast.literal_eval(v) for k, _, v in (o.partition("=") for o in args.agent_option)}
        agent = get_agent("fbe", mapper, **options)
        played = VmapWrapper(mapper.with_cloud(agent.reads_cloud))  # the maps FBE reads: M2D and labels

        def policy(carry, state, key):
            return jax.vmap(agent.act)(carry, agent_view(state), jax.random.split(key, batch))

        fstate = (jax.jit(played.reset)(keys), jax.vmap(agent.init)(keys))
        us["fbe"] = profile("fbe", bench_common.make_rollout(played.step, batch, steps, first_action=1, policy=policy,
                                                             donate=True),
                            (fstate, jax.random.PRNGKey(1)), thread=True, **common)
        del fstate
    print("\n# summary (us per env step): " + ", ".join(f"{k} {v:.2f}" for k, v in us.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
