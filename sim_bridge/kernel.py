"""The batched core's evidence-fusion step, compiled with numba (``sim_bridge.compiled`` binds
it, and the observation kernel, to one core's arrays).

A step of the numpy path (``sim_bridge.batch``, ``sim_bridge.beliefs``) is about 390 small
numpy calls of 1-3 us each, so one episode's step costs ~1 ms whatever the area; here it is one
compiled call (``advance``; under the field protocol ``step``, then numpy's completion check).
It follows the numpy path cell for cell and in the same order: headings, moves, collisions,
sensing, counts and beliefs are the same integers and floats; beliefs and uncertainties come
from tables that numpy computes (``from_counts`` and ``np.exp`` of the same float32 values);
float sums follow numpy's own pairwise order. ``tests/sim_bridge/test_kernel.py`` steps both
paths side by side.

It serves evidence fusion without the station rule (the paper protocol and the field
protocol's map rules; the field protocol's completion check stays numpy). It needs numba (the
``sim`` extra); without it, or with ``USV_SWARM_JIT=0``, the core takes the numpy path.
Compiled code is cached beside the module, so only the first process on a machine compiles
(about 20 s). numba keys that cache on this file alone, while the step also compiles
``runtime.avoid.joint_headings`` and takes the structures of ``sim_bridge.kernel_data``:
``_drop_stale_cache`` drops this module's and ``sim_bridge.compiled``'s cache when either
changes, so no process runs an old collision rule or unpickles a structure that is gone.
"""

from __future__ import annotations

import hashlib
import inspect
import os
from pathlib import Path

import numpy as np

from runtime.avoid import joint_headings

try:
    import numba
except ImportError:  # the numpy path serves
    numba = None

ENABLED = numba is not None and os.environ.get("USV_SWARM_JIT", "1") != "0"


def _drop_stale_cache() -> None:
    cache = Path(__file__).parent / "__pycache__"
    stamp = cache / "kernel.joint.sha256"
    try:
        named = (Path(__file__).parent / "kernel_data.py").read_text()
        digest = hashlib.sha256((inspect.getsource(joint_headings) + named).encode()).hexdigest()
        if stamp.is_file() and stamp.read_text() == digest:
            return
        for f in [*cache.glob("kernel.*.nb[ic]"), *cache.glob("compiled.*.nb[ic]")]:
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except (OSError, TypeError):  # no source or a read-only install: numba keeps its own checks
        pass


if ENABLED:
    _drop_stale_cache()


def _jit(f):
    return numba.njit(cache=True, nogil=True)(f) if numba is not None else f


@_jit
def _leaf(a, lo, n):
    """numpy's pairwise float64 sum of at most 128 values (``pairwise_sum_DOUBLE``'s leaves)."""
    if n < 8:
        res = 0.0
        for k in range(lo, lo + n):
            res += a[k]
        return res
    r = a[lo : lo + 8].copy()
    k = 8
    while k < n - n % 8:
        for q in range(8):
            r[q] += a[lo + k + q]
        k += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while k < n:
        res += a[lo + k]
        k += 1
    return res


@_jit
def pairwise_sum(a, lo, n):
    """``a[lo:lo + n].sum()`` in numpy's order (as ``.sum(dtype=np.float64)`` of float32 values
    too): halves split at a multiple of 8 down to leaves of at most 128, added back pairwise.
    Iterative, since numba's cache does not load recursive functions safely."""
    if n <= 128:
        return _leaf(a, lo, n)
    los, ns = np.empty(64, dtype=np.int64), np.empty(64, dtype=np.int64)
    seen, vals = np.zeros(64, dtype=np.bool_), np.empty(64)
    los[0], ns[0], top, nv = lo, n, 1, 0
    while top:
        top -= 1
        first, m = los[top], ns[top]
        if m <= 128:
            vals[nv] = _leaf(a, first, m)
            nv += 1
        elif seen[top]:  # both halves done: they are the last two values
            vals[nv - 2] += vals[nv - 1]
            nv -= 1
        else:
            m2 = m // 2
            m2 -= m2 % 8
            seen[top] = True
            top += 1
            los[top], ns[top], seen[top] = first + m2, m - m2, False
            top += 1
            los[top], ns[top], seen[top] = first, m2, False
            top += 1
    return vals[0]


LUT = 256
"""Count pairs below this (per half) take their belief and uncertainty from a table that numpy
computes (``from_counts``, then ``np.exp`` of the same float32 values); beyond (a cell seen over
255 times either way), float32 arithmetic here gives the same belief and an uncertainty within
an ulp of numpy's ``exp``. Belief and uncertainty of a pair lie side by side in the table, and
256 x 256 pairs (512 KB) stay in cache: the table's misses cost more than the arithmetic."""


@_jit
def _decode(packed, lut, st):
    """(belief, uncertainty) float32 of a packed count: ``runtime.belief.from_counts`` and
    ``exp(-beta |T|)`` as ``Beliefs.apply`` computes them."""
    pos, neg = packed & 0xFFFF, packed >> 16
    if pos < lut.shape[0] and neg < lut.shape[1]:
        return lut[pos, neg, 0], lut[pos, neg, 1]
    t = np.float32(pos) * st.q_hit + np.float32(neg) * st.q_miss
    return t, np.exp(abs(t) * st.neg_beta)


@_jit
def _absorb(b, i, j, cells, delta, n_cells, st, deta, touched, n_touched):
    """Holder i of episode b takes ``delta`` (packed counts) of source j at ``cells``; the
    beliefs and statistics follow (``Beliefs.absorb`` and ``apply``). Returns the new
    number of touched cells (``touched`` has room for every write of one episode's step)."""
    cnt, tot, T, lut, thr = st.cnt, st.tot, st.logodds, st.lut, st.thr
    decl_start, target_flat, crossed, n_declared = st.decl_start, st.target_flat, st.crossed, st.n_declared
    for s in range(n_cells):
        c = cells[s]
        d = delta[s]
        if j >= 0:
            cnt[b, i, j, c] += d
        before = tot[b, i, c]
        after = before + d
        tot[b, i, c] = after
        old = T[b, i, c]
        new, eta_after = _decode(after, lut, st)
        T[b, i, c] = new
        od, nd = old <= -thr, new <= -thr
        if od != nd:
            sign = 1 if nd else -1
            fresh = not decl_start[b, i, c]
            if st.true_only:
                fresh = fresh and target_flat[b, c]
            if fresh:
                crossed[b, i] += sign
            n_declared[b, i] += sign
            touched[n_touched] = (b * cnt.shape[1] + i) * T.shape[2] + c
            n_touched += 1
        if st.count_unresolved:
            st.n_unresolved[b, i] += np.int64(abs(new) < thr) - np.int64(abs(old) < thr)
        deta[s] = np.float64(eta_after - _decode(before, lut, st)[1])
    st.eta_sum[b, i] += pairwise_sum(deta, 0, n_cells)
    return n_touched


@_jit
def _differences(src, cpy, changed, delta):
    """Cells where ``src`` and ``cpy`` differ, ascending, and ``src - cpy`` there; the count.
    Blocks of 64 are screened first with a vectorisable OR, since copies mostly agree."""
    k, p = 0, src.size
    for c0 in range(0, p, 64):
        c1 = min(c0 + 64, p)
        acc = 0
        for c in range(c0, c1):
            acc |= src[c] ^ cpy[c]
        if acc:
            for c in range(c0, c1):
                if src[c] != cpy[c]:
                    changed[k] = c
                    delta[k] = src[c] - cpy[c]
                    k += 1
    return k


@_jit
def _masked_best(allowed, cost, turn):
    """The allowed heading of least ``cost``, ties to the smaller ``turn`` from the current
    heading, then the lower index (the keys of ``nearest_allowed`` and ``avoid``)."""
    best, key_best = 0, np.iinfo(np.int64).max
    for a in range(8):
        if allowed[a]:
            key = cost[a] * 64 + turn[a] * 8 + a
            if key < key_best:
                best, key_best = a, key
    return best


_joint = _jit(joint_headings)


@_jit
def _choose(b, actions, motion, r_d2, r_b, rule, taken, overridden):
    """Taken headings of episode b: the nearest allowed to the request, then the collision rule
    (``runtime.grid.nearest_allowed``; ``rule`` 1 ``runtime.avoid.avoid``, 2
    ``runtime.avoid.joint_headings``)."""
    pos, head, mask, circ, bearing = motion.pos, motion.head, motion.mask, motion.circ, motion.bearing
    n = pos.shape[1]
    for i in range(n):
        if actions[b, i] < 0 or actions[b, i] > 7:
            raise ValueError("headings are 0..7")
        taken[b, i] = _masked_best(mask[b, i], circ[actions[b, i]], circ[head[b, i]])
        overridden[b, i] = False
    if rule == 2:
        near = False  # the rule can act only where two vehicles are within R_d or two cells
        for i in range(n):
            for j in range(i + 1, n):
                dx, dy = pos[b, j, 0] - pos[b, i, 0], pos[b, j, 1] - pos[b, i, 1]
                near = near or dx * dx + dy * dy < r_d2 or max(abs(dx), abs(dy)) <= 2
        if near:
            wide = np.empty((n, 8), dtype=np.bool_)
            for i in range(n):
                x, y = pos[b, i, 0], pos[b, i, 1]
                free = motion.free_pat[b, y, x]
                pat = free if free != 0 else motion.inside_pat[y, x]
                for a in range(8):
                    wide[i, a] = motion.bits[pat, a]
            request = taken[b].copy()
            _joint(
                pos[b],
                head[b],
                mask[b],
                wide,
                request,
                r_d2,
                bearing,
                r_b,
                circ,
                motion.dxy,
                taken[b],
                overridden[b],
            )
        return
    if rule != 1:
        return
    for i in range(n):
        cost = np.zeros(8, dtype=np.int64)
        active = False
        for j in range(n):
            dx, dy = pos[b, j, 0] - pos[b, i, 0], pos[b, j, 1] - pos[b, i, 1]
            if j != i and dx * dx + dy * dy < r_d2:
                active = True
                away = (bearing[dy + r_b, dx + r_b] + 4) % 8
                for a in range(8):
                    cost[a] += circ[away, a]
        if active:
            taken[b, i] = _masked_best(mask[b, i], cost, circ[head[b, i]])
            overridden[b, i] = True


@_jit
def step(e, actions, u, geo, st, motion, out, work):
    """Steps 1-4 of ``BatchCore.step`` for running episodes ``e``: headings, moves,
    collisions, sensing, own evidence, fusion and the declared-at-start bookkeeping.
    ``work``: scratch buffers (``CompiledCore.work``), reused from call to call."""
    pad, wp, width, height, disc, inside_p = geo.pad, geo.wp, geo.width, geo.height, geo.disc, geo.inside_p
    pos, head, dxy, contact_prev = motion.pos, motion.head, motion.dxy, motion.contact_prev
    taken, overridden, hit, centre = out.taken, out.overridden, out.hit, out.centre
    cnt, tot, T, thr, target_flat, crossed = st.cnt, st.tot, st.logodds, st.thr, st.target_flat, st.crossed
    n, s_n = pos.shape[1], disc.size
    cells, inc, all_cells, deta, touched = work.cells, work.inc, work.all_cells, work.deta, work.touched
    c_new, c_old, contact = work.c_new, work.c_old, work.contact
    tf, df = T.reshape(-1), st.decl_start.reshape(-1)
    for ee in range(e.size):
        b = e[ee]
        n_touched = 0
        _choose(b, actions, motion, geo.r_d2, geo.r_b, geo.rule, taken, overridden)
        for i in range(n):
            c_old[i] = pos[b, i, 1] * (width + 2) + pos[b, i, 0]
            a = taken[b, i]
            pos[b, i, 0] += dxy[a, 0]
            pos[b, i, 1] += dxy[a, 1]
            head[b, i] = a
            c_new[i] = pos[b, i, 1] * (width + 2) + pos[b, i, 0]
            if not (0 <= pos[b, i, 0] < width and 0 <= pos[b, i, 1] < height):
                raise ValueError("a vehicle left the area: its action mask is stale")
        for i in range(n):
            x = min(max(pos[b, i, 0], 0), width - 1)
            y = min(max(pos[b, i, 1], 0), height - 1)
            h = motion.obst[b, y, x]
            for j in range(n):
                if j != i and (c_new[i] == c_new[j] or (c_new[i] == c_old[j] and c_new[j] == c_old[i])):
                    h = True
            hit[b, i] = h
        motion.steps[b] += 1
        # sensing and own evidence, every vehicle before any fusion
        for i in range(n):
            centre[b, i] = (pos[b, i, 1] + pad) * wp + pos[b, i, 0] + pad
            for s in range(s_n):
                c = centre[b, i] + disc[s]
                all_cells[i, s] = c
                if not inside_p[c]:
                    inc[i, s] = 0
                elif u[ee, i, s] < (geo.d32 if target_flat[b, c] else geo.f32):
                    inc[i, s] = 1
                else:
                    inc[i, s] = 1 << 16
            crossed[b, i] = 0
        # The rows of the counts and beliefs are mostly out of cache in a large batch: loads
        # alone first keep many misses in flight, then the updates find them in cache (about
        # a tenth of the step at batch 128, 100 x 100, measured with much noise).
        warm = 0
        for i in range(n):
            for s in range(s_n):
                c = all_cells[i, s]
                warm ^= cnt[b, i, i, c] ^ tot[b, i, c] ^ np.int32(T[b, i, c] < 0)
        work.sink[0] = warm  # a store keeps the loads from being optimised away
        for i in range(n):
            for s in range(s_n):
                cells[s] = all_cells[i, s]
                c = cells[s]
                cnt[b, i, i, c] += inc[i, s]
            n_touched = _absorb(b, i, -1, cells, inc[i], s_n, st, deta, touched, n_touched)
        for i in range(n):
            out.eta_sensed[b, i] = st.eta_sum[b, i]  # own sensing only: RewardConfig.guide_own
        for i in range(n):  # runtime.fusion.neighbours at the new positions, self excluded
            for j in range(n):
                dx, dy = pos[b, j, 0] - pos[b, i, 0], pos[b, j, 1] - pos[b, i, 1]
                contact[i, j] = j != i and dx * dx + dy * dy < geo.r_c2
        # fusion: sources heard last step too give this step's increment, in ascending order
        for i in range(n):
            for j in range(n):
                if contact[i, j] and contact_prev[b, i, j]:
                    n_touched = _absorb(b, i, j, all_cells[j], inc[j], s_n, st, deta, touched, n_touched)
        # first contact after a gap: the whole difference of source and copy
        for i in range(n):
            for j in range(n):
                if contact[i, j] and not contact_prev[b, i, j]:
                    k = _differences(cnt[b, j, j], cnt[b, i, j], work.changed, work.delta)
                    if k:
                        n_touched = _absorb(
                            b, i, j, work.changed, work.delta, k, st, deta, touched, n_touched
                        )
        contact_prev[b] = contact
        for k in range(n_touched):
            df[touched[k]] = tf[touched[k]] <= -thr


@_jit
def finish(e, geo, st, motion, out, fin):
    """Step 5 of ``BatchCore.step`` under the paper protocol: rewards, outcomes, next masks."""
    o_off, o_dist, obst_only, r_o, cells_n, k_max = (
        geo.o_off,
        geo.o_dist,
        geo.obst_only,
        geo.r_o,
        geo.cells_n,
        geo.k_max,
    )
    rw, target_idx, inside_p = geo.rewards, geo.target_idx, geo.inside_p
    eta_prev, reward, found_step = fin.eta_prev, fin.reward, fin.found_step
    pos, hit, centre, eta_sensed = motion.pos, out.hit, out.centre, out.eta_sensed
    T, target_flat, crossed, eta_sum, thr = st.logodds, st.target_flat, st.crossed, st.eta_sum, st.thr
    n, p = pos.shape[1], T.shape[2]
    closeness = np.empty(o_off.size)
    now = np.empty(n)
    for ee in range(e.size):
        b = e[ee]
        for i in range(n):
            now[i] = eta_sum[b, i] / cells_n
            m = 0
            for o in range(o_off.size):
                near = obst_only[b, centre[b, i] + o_off[o]] and o_dist[o] < r_o
                m += near
                closeness[o] = (r_o - o_dist[o]) if near else 0.0
            r_obst = (
                -(pairwise_sum(closeness, 0, o_off.size) / max(m, 1)) / rw.beta_omega - rw.penalty * hit[b, i]
            )
            drop = eta_prev[b, i] - (eta_sensed[b, i] / cells_n if rw.own else now[i])
            guide = rw.beta_4 * drop / max(eta_prev[b, i], 1e-12)
            reward[b, i] = (rw.beta_1 * crossed[b, i] + guide) + r_obst
            eta_prev[b, i] = now[i]
        k = motion.steps[b]
        for i in range(n):
            fin.traj[b, k, i, 0] = pos[b, i, 0]
            fin.traj[b, k, i, 1] = pos[b, i, 1]
        fin.eta_hist[b, k] = np.float32(pairwise_sum(now, 0, n) / n)
        found = True
        for q in range(target_idx.shape[1]):
            seen = False
            for i in range(n):
                seen = seen or T[b, i, target_idx[b, q]] <= -thr
            found = found and seen
        if found and found_step[b] < 0:
            found_step[b] = k
            same = True
            for c in range(p):
                union = False
                for i in range(n):
                    union = union or T[b, i, c] <= -thr
                same = same and (union and inside_p[c]) == target_flat[b, c]
            fin.exact[b] = same
        crash = False
        for i in range(n):
            crash = crash or hit[b, i]
        fin.collided[b] = fin.collided[b] or crash
        end = found or crash or k >= k_max
        if end:
            kf = np.float64(k)
            time_r = rw.beta_3 * (
                k_max - kf + rw.gamma_1 * max(rw.k_1 - kf, 0.0) + rw.gamma_2 * max(rw.k_2 - kf, 0.0)
            )
            term = rw.beta_2 * found + (time_r if (found or rw.on_failure) else 0.0)
            for i in range(n):
                reward[b, i] += term
        fin.ended[b] = end
        fin.done[b] = fin.done[b] or end
    masks(e, pos, motion.head, motion.mask, geo.free_pat, geo.inside_pat, geo.mask_table, geo.bits)


@_jit
def advance(e, actions, u, geo, st, motion, out, work, fin_geo, fin):
    """A whole step under the paper protocol, ``step`` then ``finish``: one call from Python."""
    step(e, actions, u, geo, st, motion, out, work)
    finish(e, fin_geo, st, motion, out, fin)


@_jit
def masks(e, pos, head, mask, free_pat, inside_pat, mask_table, bits):
    """The next action masks of episodes ``e`` (``BatchCore._update_masks``)."""
    for ee in range(e.size):
        b = e[ee]
        for i in range(pos.shape[1]):
            x, y = pos[b, i, 0], pos[b, i, 1]
            free = free_pat[b, y, x]
            for a in range(8):
                mask[b, i, a] = bits[inside_pat[y, x], a] if free == 0 else mask_table[head[b, i], free, a]
