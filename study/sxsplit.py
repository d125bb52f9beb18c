"""Split a large SX function into a chain of small ones, so a C compiler stays fast.

gcc's optimiser is superlinear in the size of one C function: the generated code of a
35k-instruction SX function takes minutes at -O2, a 4k one about a second.  :func:`split`
replays the function's instruction list (the same operations in the same order, so the
numbers are bit-identical) in chunks of at most ``max_instructions``; the work values still
live at a chunk boundary become the outputs of one chunk and inputs of the next.  The result
is an MX function with the original signature whose calls are the chunk SX functions, which
CasADi's code generator writes as separate C functions.
"""
from __future__ import annotations

import casadi as ca

DEFAULT_CHUNK = 4000


def _live_before(fn: ca.Function, boundaries: list[int]) -> dict[int, list[int]]:
    """Work slots read at or after each boundary before being written again (backward scan)."""
    wanted, live, out = set(boundaries), set(), {}
    for k in range(fn.n_instructions() - 1, -1, -1):
        op = fn.instruction_id(k)
        if op != ca.OP_OUTPUT:
            live.difference_update(fn.instruction_output(k))
        if op not in (ca.OP_INPUT, ca.OP_CONST):
            live.update(fn.instruction_input(k))
        if k in wanted:
            out[k] = sorted(live)
    return out


def split(fn: ca.Function, max_instructions: int = DEFAULT_CHUNK) -> ca.Function:
    """An MX function equal to the SX function ``fn``, made of chunk SX functions."""
    n = fn.n_instructions()
    if n <= max_instructions:
        return fn
    boundaries = list(range(0, n, max_instructions))
    live = _live_before(fn, boundaries[1:])
    live[n] = []
    in_nnz = [fn.sparsity_in(i).nnz() for i in range(fn.n_in())]
    mx_in = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    mx_nz_in = [ca.vec(ca.MX(x)[fn.sparsity_in(i).find()]) if in_nnz[i] else ca.MX(0, 1)
                for i, x in enumerate(mx_in)]
    out_nz = [[None] * fn.sparsity_out(i).nnz() for i in range(fn.n_out())]
    carried_mx: list = []  # MX values of the live slots entering the current chunk
    for c, start in enumerate(boundaries):
        stop = min(start + max_instructions, n)
        entering = live.get(start, [])
        leaving = live[stop] if stop in live else []
        sx_in = [ca.SX.sym(f"in{i}", in_nnz[i]) for i in range(fn.n_in())]
        carried = ca.SX.sym("live", len(entering))
        work = {slot: carried[k] for k, slot in enumerate(entering)}
        produced = []  # (output index, nz, expression)
        for k in range(start, stop):
            op = fn.instruction_id(k)
            ins, outs = fn.instruction_input(k), fn.instruction_output(k)
            if op == ca.OP_INPUT:
                work[outs[0]] = sx_in[ins[0]][ins[1]]
            elif op == ca.OP_OUTPUT:
                produced.append((outs[0], outs[1], work[ins[0]]))
            elif op == ca.OP_CONST:
                work[outs[0]] = ca.SX(fn.instruction_constant(k))
            elif len(ins) == 1:
                work[outs[0]] = ca.SX.unary(op, work[ins[0]])
            else:
                work[outs[0]] = ca.SX.binary(op, work[ins[0]], work[ins[1]])
        chunk_out = [work[slot] for slot in leaving] + [e for _, _, e in produced]
        chunk = ca.Function(f"{fn.name()}_part{c}", [*sx_in, carried], [ca.vertcat(*chunk_out) if chunk_out
                                                                         else ca.SX(0, 1)])
        result = chunk(*mx_nz_in, ca.vertcat(*carried_mx) if carried_mx else ca.MX(0, 1))
        carried_mx = [result[k] for k in range(len(leaving))]
        for k, (i, nz, _) in enumerate(produced):
            out_nz[i][nz] = result[len(leaving) + k]
    outputs = []
    for i, values in enumerate(out_nz):
        sp = fn.sparsity_out(i)
        values = [v if v is not None else ca.MX(0) for v in values]
        outputs.append(ca.MX(sp, ca.vertcat(*values)) if values else ca.MX(sp))
    return ca.Function(fn.name(), mx_in, outputs, fn.name_in(), fn.name_out())
