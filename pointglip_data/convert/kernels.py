"""Compiled kernels of the conversion hot path (numba, no Python per point).

Measured in tools/bench_convert.py: the per-camera projection, splat and culling cost several times more as
numpy passes over temporaries than as one compiled loop, because each point touches up to size_x * size_y
pixels and the arrays are small (three columns) or scattered (pixel windows).
"""

from __future__ import annotations

import platform

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

WEIGHTED, ZBUFFER = 0, 1


BAND_ROWS = 32  # image rows splatted at a time: a band's accumulator (2 x 32 x 1600 x 4 B = 400 KiB) stays in L2
TILE = 32  # pixels per row tile: the splat marks the tiles it writes, and finishing and clearing visit only those


@njit(cache=True, nogil=True, inline="always")
def _mark(lit, r, x0, sx, width):
    """Mark the tiles of band row `r` that the window columns [x0, x0 + sx) meet within the image (`lit`:
    (tiles per row, band rows) uint8, a tile's rows adjacent)."""
    for t in range(max(x0, 0) // TILE, (min(x0 + sx, width) - 1) // TILE + 1):
        lit[t, r] = 1


@njit(cache=True, nogil=True, inline="always")
def _splat_point(acc_w, acc_d, lit, wx, u, v, d, width, y_lo, y_hi, sx, sy, mode):
    """Add one point's window rows in [y_lo, y_hi) to the band accumulators (weight `acc_w`, weighted depth
    `acc_d`: (y_hi - y_lo) * width float32, row 0 = image row y_lo) and mark them in `lit`.

    Weights are > 0 (the window's farthest pixel centre is sx / 2 < rx from the point), so a pixel was written
    iff its weight is not 0; a z-buffer keeps weight 1 and the nearest depth. `wx` (>= sx float64) is scratch
    for the column weights, computed once per point rather than once per pixel. The window must meet the image's
    columns.
    """
    x0 = int(np.floor(u - sx / 2.0 + 0.5))
    y0 = int(np.floor(v - sy / 2.0 + 0.5))
    rx = sx / 2.0 + 0.5
    ry = sy / 2.0 + 0.5
    df = np.float32(d)
    ja = max(0, -x0)
    jb = min(sx, width - x0)
    if mode == WEIGHTED:
        for jx in range(ja, jb):
            wx[jx] = 1.0 - abs(x0 + jx + 0.5 - u) / rx
    for jy in range(max(0, y_lo - y0), min(sy, y_hi - y0)):
        y = y0 + jy
        wy = 1.0 - abs(y + 0.5 - v) / ry
        _mark(lit, y - y_lo, x0, sx, width)
        row = (y - y_lo) * width + x0
        for jx in range(ja, jb):
            k = row + jx
            if mode == WEIGHTED:
                w = np.float32(wy * wx[jx])
                acc_w[k] += w
                acc_d[k] += w * df
            elif acc_w[k] == 0.0 or df < acc_d[k]:
                acc_w[k] = 1.0
                acc_d[k] = df


GRID = 32  # uv on the converter's 1/32 px grid: the splat's weights take 32 x 32 values, looked up from a table
TABLE_MAX = 64  # windows of at most this many pixels use the table (32 * 32 * 64 float32 = 256 KiB)


@njit(cache=True, nogil=True)
def no_table():
    """An empty float32 (1, 1, 0, 0) array: no weight table (`splat_into` makes one if it needs it)."""
    return np.zeros((1, 1, 0, 0), dtype=np.float32)


@njit(cache=True, nogil=True)
def weight_table(sx, sy):
    """(GRID, GRID, sy, sx) float32 tent weights of a point whose window origin offsets are (fy, fx) / GRID px
    (`splat_into` takes them; making them costs ~0.07 ms, so a caller splatting many maps keeps them).

    On the grid, x0 + jx + 0.5 - u is exact in float64 and depends only on that offset, so each entry is
    bit-for-bit the weight the per-pixel formula gives."""
    rx = sx / 2.0 + 0.5
    ry = sy / 2.0 + 0.5
    table = np.empty((GRID, GRID, sy, sx), dtype=np.float32)
    wx = np.empty(sx, dtype=np.float64)
    for fy in range(GRID):
        v = fy / GRID + sy / 2.0 - 0.5  # a point whose window starts at row 0 with this offset
        for fx in range(GRID):
            u = fx / GRID + sx / 2.0 - 0.5
            for jx in range(sx):
                wx[jx] = 1.0 - abs(jx + 0.5 - u) / rx
            for jy in range(sy):
                wy = 1.0 - abs(jy + 0.5 - v) / ry
                for jx in range(sx):
                    table[fy, fx, jy, jx] = np.float32(wy * wx[jx])
    return table


@njit(cache=True, nogil=True, inline="always")
def _grid_cell(u, v, sx, sy):
    """(x0, y0, fx, fy): a point's window origin (pixels) and its offset on the 1/GRID grid; fx = -1 if off it."""
    gx = u - sx / 2.0 + 0.5
    gy = v - sy / 2.0 + 0.5
    x0 = np.floor(gx)
    y0 = np.floor(gy)
    fx = (gx - x0) * GRID
    fy = (gy - y0) * GRID
    ix = int(fx)
    iy = int(fy)
    if ix != fx or iy != fy:
        ix = -1
    return int(x0), int(y0), ix, iy


@njit(cache=True, nogil=True)
def _splat_band(acc_w, acc_d, lit, table, wx, idx, u, v, depth, width, y_lo, y_hi, sx, sy, mode):
    """Splat the points `idx` (in order) into the band of image rows [y_lo, y_hi) (see `_splat_point`); with a
    weight `table`, points on its grid look their weights up."""
    use_table = table.shape[2] == sy and table.shape[3] == sx
    for s in range(idx.shape[0]):
        i = idx[s]
        if use_table:
            x0, y0, fx, fy = _grid_cell(u[i], v[i], sx, sy)
            if fx >= 0:
                df = np.float32(depth[i])
                ja = max(0, -x0)
                jb = min(sx, width - x0)
                for jy in range(max(0, y_lo - y0), min(sy, y_hi - y0)):
                    r = y0 + jy - y_lo
                    _mark(lit, r, x0, sx, width)
                    for jx in range(ja, jb):
                        w = table[fy, fx, jy, jx]
                        acc_w[r * width + x0 + jx] += w
                        acc_d[r * width + x0 + jx] += w * df
                continue
        _splat_point(acc_w, acc_d, lit, wx, u[i], v[i], depth[i], width, y_lo, y_hi, sx, sy, mode)


def _contiguous_1d(dtype: types.Type, *arrays: types.Type) -> bool:
    """Every one of `arrays` is typed as a contiguous 1-D array of `dtype` (what the intrinsics index)."""
    return all(isinstance(a, types.Array) and a.dtype == dtype and a.ndim == 1 and a.layout == "C" for a in arrays)


def _element_at(context, builder, array_type, array, index, as_type):
    """An intrinsic's LLVM pointer to array[index] (a `_contiguous_1d` array), cast to point at `as_type`."""
    data = context.make_array(array_type)(context, builder, array).data
    return builder.bitcast(builder.gep(data, [index], inbounds=True), as_type.as_pointer())


@intrinsic
def _add_4_lanes(typingctx, acc_w, acc_d, table, k, tj, df):
    """acc_w[k:k + 4] += table[tj:tj + 4] and acc_d[k:k + 4] += table[tj:tj + 4] * df (float32 1-D arrays,
    unsigned k and tj, float32 df), each as one 4-lane load, multiply, add and store.

    Every lane is the same IEEE multiply and add as scalar statements would be, in the same order (no fused
    multiply-add), so the sums are bit for bit theirs. Written out because numba builds with LLVM's SLP
    vectoriser off (numba#8852: it miscompiled code), which leaves each of a point's 32 updates a scalar one."""
    if not _contiguous_1d(types.float32, acc_w, acc_d, table) or df != types.float32:
        return None
    sig = types.void(acc_w, acc_d, table, k, tj, df)

    def codegen(context, builder, signature, args):
        lanes = ir.VectorType(ir.FloatType(), 4)
        w_at, d_at, t_at = (
            _element_at(context, builder, t, a, i, lanes)
            for t, a, i in zip(signature.args, args, (args[3], args[3], args[4]))
        )
        weights = builder.load(t_at, align=4)
        depth = builder.insert_element(ir.Constant(lanes, ir.Undefined), args[5], ir.IntType(32)(0))
        depth = builder.shuffle_vector(depth, depth, ir.Constant(ir.VectorType(ir.IntType(32), 4), [0, 0, 0, 0]))
        w_sum = builder.fadd(builder.load(w_at, align=4), weights)
        d_sum = builder.fadd(builder.load(d_at, align=4), builder.fmul(weights, depth))
        builder.store(w_sum, w_at, align=4)
        builder.store(d_sum, d_at, align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _mark_4_rows(typingctx, flat_lit, at):
    """flat_lit[at:at + 4] = 1 (uint8 1-D array, unsigned at) as one 4-byte store: a tile's four window rows."""
    if not _contiguous_1d(types.uint8, flat_lit):
        return None
    sig = types.void(flat_lit, at)

    def codegen(context, builder, signature, args):
        word = _element_at(context, builder, signature.args[0], args[0], args[1], ir.IntType(32))
        builder.store(ir.IntType(32)(0x01010101), word, align=1)
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True)
def _splat_band_4x4(acc_w, acc_d, lit, table, wx, idx, u, v, depth, width, y_lo, y_hi):
    """`_splat_band` for the default 4 x 4 window with a table: each window row is one 4-lane update
    (`_add_4_lanes`), and a window wholly inside the band marks each of its (one or two) tiles' four rows with
    one store (`lit` keeps a tile's rows adjacent); a window that crosses the band's edge adds only its rows
    inside the band (the same terms as `_splat_band`); windows that leave the image's columns, or off the grid,
    take the general path. Indices are unsigned (no negative-index wrap-around code)."""
    flat_table = table.reshape(-1)
    flat_lit = lit.reshape(-1)
    band = np.uint64(lit.shape[1])
    w_ = np.uint64(width)
    rows = y_hi - y_lo
    for s in range(idx.shape[0]):
        i = idx[s]
        # `_grid_cell` in integers: on the grid, u * GRID is a whole number, and so the window origin
        # (u - 1.5) * GRID = u * GRID - 48 splits into pixel (>> 5) and offset (& 31) exactly
        gu = u[i] * GRID
        gv = v[i] * GRID
        iu = int(gu)
        iv = int(gv)
        x0 = (iu - 48) >> 5
        y0 = (iv - 48) >> 5
        fx = (iu - 48) & 31
        fy = (iv - 48) & 31
        if iu != gu or iv != gv:
            fx = -1
        if fx < 0 or x0 < 0 or x0 + 4 > width:
            _splat_band(acc_w, acc_d, lit, table, wx, idx[s : s + 1], u, v, depth, width, y_lo, y_hi, 4, 4, WEIGHTED)
            continue
        df = np.float32(depth[i])
        x = np.uint64(x0)
        t0 = x // np.uint64(TILE)
        t1 = (x + np.uint64(3)) // np.uint64(TILE)
        t = np.uint64((fy * GRID + fx) * 16)
        top = y0 - y_lo
        if 0 <= top and top + 4 <= rows:  # the common case: every row of the window is in the band
            r = np.uint64(top)
            _mark_4_rows(flat_lit, t0 * band + r)
            _mark_4_rows(flat_lit, t1 * band + r)
            k = r * w_ + x
            for jy in range(4):
                j = np.uint64(jy)
                _add_4_lanes(acc_w, acc_d, flat_table, k + j * w_, t + np.uint64(4) * j, df)
            continue
        for jy in range(max(0, -top), min(4, rows - top)):
            r = np.uint64(top + jy)
            flat_lit[t0 * band + r] = 1
            flat_lit[t1 * band + r] = 1
            _add_4_lanes(acc_w, acc_d, flat_table, r * w_ + x, t + np.uint64(4 * jy), df)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _finish_run(acc_w, acc_d, out):
    """out = acc_d / acc_w where acc_w != 0 (else 0) over one tile, which is left zero in the accumulators.
    Branch-free (IEEE division, 0 / 0 discarded), so the compiler can vectorise it."""
    for xi in range(acc_w.shape[0]):
        x = np.uint64(xi)
        w = acc_w[x]
        q = acc_d[x] / w
        out[x] = q if w != 0.0 else np.float32(0.0)
        acc_w[x] = 0.0
        acc_d[x] = 0.0


STREAM_ALIGN = 32  # bytes: a map whose rows start at multiples of this is written with non-temporal stores


def _store_streamed(builder, value, pointer):
    """A non-temporal store of `value` (8 float32 lanes) at `pointer` (STREAM_ALIGN-aligned)."""
    store = builder.store(value, pointer, align=STREAM_ALIGN)
    store.set_metadata("nontemporal", builder.module.add_metadata([ir.IntType(32)(1)]))


def stream_aligned_zeros(height: int, width: int) -> np.ndarray:
    """(height, width) float32 zeros starting at a STREAM_ALIGN-byte boundary: a map `splat_into` streams to
    (numpy's own arrays are 16-byte aligned)."""
    pad = STREAM_ALIGN // 4
    flat = np.zeros(height * width + pad, dtype=np.float32)
    skip = (-(flat.ctypes.data // 4)) % pad  # float32 data starts at a multiple of 4 bytes
    return flat[skip : skip + height * width].reshape(height, width)


@njit(cache=True, nogil=True, inline="always")
def _streams(out, width):
    """Whether the whole tiles of the (H * W) map `out` are written with non-temporal stores: its rows start
    at STREAM_ALIGN-byte boundaries (`stream_aligned_zeros`)."""
    return out.ctypes.data % STREAM_ALIGN == 0 and (4 * width) % STREAM_ALIGN == 0


@intrinsic
def _finish_tile_streamed(typingctx, acc_w, acc_d, out, a, o):
    """`_finish_run` over one whole tile: out[o:o + TILE] = acc_d[a:a + TILE] / acc_w[a:a + TILE] where
    acc_w != 0, else 0, and the accumulators' tile zeroed (float32 1-D arrays, unsigned a and o; out[o] must
    be STREAM_ALIGN-aligned). The same IEEE divisions, 8 lanes at a time; `out` is written with non-temporal
    stores, which do not read the map's cache lines in first: a map is 5.8 MB, written a tile at a time, and
    reading in the lines it then overwrites whole was ~19 % of the splat (six cameras of the real fixture).
    Callers fence (`_store_fence`) before anything reads `out`."""
    if not _contiguous_1d(types.float32, acc_w, acc_d, out):
        return None
    sig = types.void(acc_w, acc_d, out, a, o)

    def codegen(context, builder, signature, args):
        lanes = ir.VectorType(ir.FloatType(), 8)
        zero = ir.Constant(lanes, [0.0] * 8)

        def at(i, index):
            return _element_at(context, builder, signature.args[i], args[i], index, lanes)

        for c in range(TILE // 8):
            acc_at = builder.add(args[3], ir.IntType(64)(8 * c))
            w_at, d_at = at(0, acc_at), at(1, acc_at)
            w = builder.load(w_at, align=4)
            q = builder.fdiv(builder.load(d_at, align=4), w)
            mean = builder.select(builder.fcmp_unordered("!=", w, zero), q, zero)
            _store_streamed(builder, mean, at(2, builder.add(args[4], ir.IntType(64)(8 * c))))
            builder.store(zero, w_at, align=4)
            builder.store(zero, d_at, align=4)
        return context.get_dummy_value()

    return sig, codegen


_X86 = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")


@intrinsic
def _store_fence(typingctx):
    """A store fence: non-temporal stores before it are seen by every load after it, in any thread. On x86 an
    `sfence` (LLVM lowers a seq_cst fence to a locked instruction there, which need not order them); elsewhere
    a seq_cst fence."""
    sig = types.void()

    def codegen(context, builder, signature, args):
        if _X86:
            sfence = builder.module.declare_intrinsic("llvm.x86.sse.sfence", fnty=ir.FunctionType(ir.VoidType(), []))
            builder.call(sfence, [])
        else:
            builder.fence("seq_cst")
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True, error_model="numpy")
def _finish(acc_w, acc_d, lit, y_lo, rows, width, out, tiles, nt):
    """The marked tiles of the band of `rows` rows from image row `y_lo` into `out` (the weighted mean; a
    z-buffer's weight is 1, so its depth; pixels no point fell on stay 0, as `out` is there), cleared in the
    accumulators and `lit` for the next band; each tile's image index (row * tiles per row + tile) is appended to
    `tiles`. Returns the new count. Whole tiles of a map whose rows are STREAM_ALIGN-aligned are streamed
    (`_finish_tile_streamed`: the caller fences)."""
    per_row = lit.shape[0]
    start = y_lo * width
    streamed = _streams(out, width)
    for r in range(rows):
        for t in range(per_row):
            if lit[t, r] == 0:
                continue
            lit[t, r] = 0
            tiles[nt] = (y_lo + r) * per_row + t
            nt += 1
            a = r * width + t * TILE
            e = min(a + TILE, (r + 1) * width)
            if streamed and e - a == TILE:
                _finish_tile_streamed(acc_w, acc_d, out, np.uint64(a), np.uint64(start + a))
            else:
                _finish_run(acc_w[a:e], acc_d[a:e], out[start + a : start + e])
    return nt


@intrinsic
def _zero_tile_streamed(typingctx, out, o):
    """out[o:o + TILE] = 0 (float32 1-D array, unsigned o, out[o] STREAM_ALIGN-aligned) with non-temporal
    stores (see `_finish_tile_streamed`)."""
    if not _contiguous_1d(types.float32, out):
        return None
    sig = types.void(out, o)

    def codegen(context, builder, signature, args):
        lanes = ir.VectorType(ir.FloatType(), 8)
        for c in range(TILE // 8):
            at = builder.add(args[1], ir.IntType(64)(8 * c))
            pointer = _element_at(context, builder, signature.args[0], args[0], at, lanes)
            _store_streamed(builder, ir.Constant(lanes, [0.0] * 8), pointer)
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _clear_tile(out, tile, per_row, width, streamed):
    y = tile // per_row
    a = y * width + (tile - y * per_row) * TILE
    e = min(a + TILE, (y + 1) * width)
    if streamed and e - a == TILE:
        _zero_tile_streamed(out, np.uint64(a))
        return
    for k in range(np.uint64(a), np.uint64(e)):
        out[k] = 0.0


@njit(cache=True, nogil=True)
def clear_tiles(out, tiles, width):
    """Zero the row tiles `tiles` (`splat_into`'s list) of the (H * W) map `out`: a reused map is cleared where
    it was written instead of over all its pixels."""
    per_row = (width + TILE - 1) // TILE
    streamed = _streams(out, width)
    for i in range(tiles.shape[0]):
        _clear_tile(out, tiles[i], per_row, width, streamed)
    _store_fence()


@njit(cache=True, nogil=True)
def clear_tiles_not_in(out, old, new, width):
    """Zero the row tiles of `old` that are not in `new` (both ascending, as `splat_into` lists them) of the
    (H * W) map `out`; all of `old` if `new` is not ascending."""
    per_row = (width + TILE - 1) // TILE
    for j in range(1, new.shape[0]):
        if new[j] <= new[j - 1]:
            clear_tiles(out, old, width)
            return
    streamed = _streams(out, width)
    j = 0
    for i in range(old.shape[0]):
        while j < new.shape[0] and new[j] < old[i]:
            j += 1
        if j < new.shape[0] and new[j] == old[i]:
            continue
        _clear_tile(out, old[i], per_row, width, streamed)
    _store_fence()


@njit(cache=True, nogil=True)
def _band_order(u, v, width, height, sx, sy, band):
    """The points of each band of `band` image rows that their windows meet, in input order: (start (B + 1,),
    order) with band b's points order[start[b]:start[b + 1]]; points whose window misses the image are in none.

    Consecutive points are mostly neighbours on a ring, in the same band: the count and the fill position of
    the current band are kept in a register while the band stays the same (incrementing start[b] and fill[b]
    point after point makes each wait for the previous one's store), and only a window's further bands (one
    that crosses a band's edge) go through memory."""
    n = u.shape[0]
    nb = (height + band - 1) // band
    first = np.empty(n, dtype=np.int32)
    last = np.empty(n, dtype=np.int32)
    start = np.zeros(nb + 1, dtype=np.int64)
    cur = 0  # the band whose count is `run`, not yet added to start[cur + 1]
    run = 0
    for i in range(n):
        x0 = int(np.floor(u[i] - sx / 2.0 + 0.5))
        y0 = int(np.floor(v[i] - sy / 2.0 + 0.5))
        ya = max(y0, 0)
        yb = min(y0 + sy, height)
        if ya >= yb or x0 >= width or x0 + sx <= 0:
            first[i] = 0
            last[i] = -1
            continue
        if band == BAND_ROWS:  # a constant divisor is a shift; a variable one costs tens of cycles a point
            f = ya // BAND_ROWS
            e = (yb - 1) // BAND_ROWS
        else:
            f = ya // band
            e = (yb - 1) // band
        first[i] = f
        last[i] = e
        if f != cur:
            start[cur + 1] += run
            cur = f
            run = 0
        run += 1
        for b in range(f + 1, e + 1):
            start[b + 1] += 1
    start[cur + 1] += run
    for b in range(nb):
        start[b + 1] += start[b]
    fill = start[:nb].copy()
    order = np.empty(start[nb], dtype=np.int32)
    cur = 0
    at = fill[0]  # fill[cur], kept here
    for i in range(n):
        f = first[i]
        e = last[i]
        if e < f:
            continue
        if f != cur:
            fill[cur] = at
            cur = f
            at = fill[f]
        order[at] = i
        at += 1
        for b in range(f + 1, e + 1):
            order[fill[b]] = i
            fill[b] += 1
    return start, order


@njit(cache=True, nogil=True)
def splat_into(u, v, depth, width, height, sx, sy, mode, acc, tiles, out, table):
    """Splat points u, v (pixels), depth (metres) into `out` (H * W float32: the map, 0 = empty; zeros, except
    that row tiles the splat writes may hold anything: they are written whole).

    `acc` (>= `accumulator_size` float32 zeros, left zero) accumulates one band of rows at a time; `tiles`
    (>= `tiles_size` int32) receives the row tiles written (see `clear_tiles`). Returns how many (tiles[:n]).
    `table`: `weight_table(sx, sy)`, or `no_table()` (then made here if it is used).

    Bands keep the accumulator in cache (a whole-image one is 11 MB at 1600x900, and the splat was bound by its
    misses); each band takes its points in input order, so every pixel sums the same terms in the same order as
    one pass over the points would: the maps do not depend on the banding, bit for bit. Into a map whose rows
    start at STREAM_ALIGN-byte boundaries (`stream_aligned_zeros`) whole tiles go by non-temporal stores."""
    band = min(BAND_ROWS, height)
    start, order = _band_order(u, v, width, height, sx, sy, band)
    lit = np.zeros(((width + TILE - 1) // TILE, band), dtype=np.uint8)  # a tile's rows adjacent
    acc_w = acc[: band * width]
    acc_d = acc[band * width : 2 * band * width]
    wx = np.empty(sx, dtype=np.float64)
    use_table = mode == WEIGHTED and sx * sy <= TABLE_MAX and u.shape[0] > 4 * GRID * GRID
    if not use_table:
        table = no_table()
    elif table.shape != (GRID, GRID, sy, sx):
        table = weight_table(sx, sy)
    nt = 0
    for b in range(start.shape[0] - 1):
        y_lo = b * band
        y_hi = min(y_lo + band, height)
        idx = order[start[b] : start[b + 1]]
        if use_table and sx == 4 and sy == 4:
            _splat_band_4x4(acc_w, acc_d, lit, table, wx, idx, u, v, depth, width, y_lo, y_hi)
        else:
            _splat_band(acc_w, acc_d, lit, table, wx, idx, u, v, depth, width, y_lo, y_hi, sx, sy, mode)
        nt = _finish(acc_w, acc_d, lit, y_lo, y_hi - y_lo, width, out, tiles, nt)
    _store_fence()
    return nt


@njit(cache=True)
def tiles_size(width: int, height: int) -> int:
    """int32 elements `splat_into` needs for its list of written tiles."""
    return height * ((width + TILE - 1) // TILE)


@njit(cache=True)
def accumulator_size(width: int, height: int) -> int:
    """float32 elements `splat_into` needs in its accumulator for a width x height map."""
    return 2 * min(BAND_ROWS, height) * width


@njit(cache=True, nogil=True)
def splat_points(u, v, depth, width, height, sx, sy, mode, acc_w, out):
    """Splat points u, v (pixels), depth (metres) into `out` (H * W float32 zeros: the map, 0 = empty); `acc_w`
    (H * W float32) is unused scratch kept for the signature (see `splat_into`, which reuses its accumulator)."""
    acc = np.zeros(accumulator_size(width, height), dtype=np.float32)
    tiles = np.empty(tiles_size(width, height), dtype=np.int32)
    splat_into(u, v, depth, width, height, sx, sy, mode, acc, tiles, out, no_table())


@njit(cache=True, nogil=True, inline="always")
def _project_point(xc, yc, zc, K, width, height, margin_x, margin_y, uv_q, depth_q, min_depth, max_depth):
    """(u, v, depth, kept) of one camera-frame point: the devkit's arithmetic (K @ p over its third
    coordinate), uv rounded to 1/uv_q px and depth to 1/depth_q m (0: exact); kept if depth is in
    [min_depth, max_depth) and the pixel within the image plus the margins (tested as uw against the margins
    times w, then as u). Branch-free, so that a loop of it vectorises: the caller compiles with
    error_model="numpy" (a rejected point's division by zero must not raise; a kept one has w != 0)."""
    w = K[2, 0] * xc + K[2, 1] * yc + K[2, 2] * zc
    uw = K[0, 0] * xc + K[0, 1] * yc + K[0, 2] * zc
    vw = K[1, 0] * xc + K[1, 1] * yc + K[1, 2] * zc
    u = uw / w
    v = vw / w
    kept = (
        (min_depth <= zc) & (zc < max_depth)
        & ~((uw < -margin_x * w) | (uw >= (width + margin_x) * w))
        & ~((vw < -margin_y * w) | (vw >= (height + margin_y) * w))
        & ~((u < -margin_x) | (u >= width + margin_x) | (v < -margin_y) | (v >= height + margin_y))
    )  # fmt: skip
    if uv_q > 0:
        u = np.rint(u * uv_q) / uv_q
        v = np.rint(v * uv_q) / uv_q
    d = zc
    if depth_q > 0:
        d = np.rint(zc * depth_q) / depth_q
    return u, v, d, kept


POINT_BLOCK = 32  # points (consecutive in ring order: an arc of one ring) bounded together
PAIR_BLOCK = 32  # consecutive ring pairs (an arc of one ring) bounded together


@njit(cache=True, nogil=True, inline="always")
def _grow(box, points, i, c, s):
    """`box` (x', y', z lo, then hi) grown to hold points[i] in the frame turned by (cos, sin) = (c, s) about z."""
    x, y, z = points[i, 0], points[i, 1], points[i, 2]
    xr = c * x + s * y
    yr = c * y - s * x
    return (min(box[0], xr), min(box[1], yr), min(box[2], z), max(box[3], xr), max(box[4], yr), max(box[5], z))


@njit(cache=True, nogil=True, inline="always")
def _store_box(out, b, box, c, s):
    out[b, 0] = c
    out[b, 1] = s
    for j in range(6):
        out[b, 2 + j] = box[j]


@njit(cache=True, nogil=True, inline="always")
def _turn(points, i):
    """(cos, sin) of the azimuth of points[i] ((1, 0) at the z axis)."""
    x, y = points[i, 0], points[i, 1]
    r = np.sqrt(x * x + y * y)
    if r == 0.0:
        return 1.0, 0.0
    return x / r, y / r


@njit(cache=True, nogil=True)
def _point_block_boxes(points, rows, block):
    """`block_bounds` rows of the points rows[b * block : (b + 1) * block] for each block b, turned towards the
    block's first point."""
    m = rows.shape[0]
    out = np.empty(((m + block - 1) // block, 8))
    for b in range(out.shape[0]):
        c, s = _turn(points, rows[b * block])
        box = (np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf)
        for p in range(b * block, min((b + 1) * block, m)):
            box = _grow(box, points, rows[p], c, s)
        _store_box(out, b, box, c, s)
    return out


@njit(cache=True, nogil=True)
def _pair_block_boxes(points, i0, i1, i2, i3, block):
    """`block_bounds` rows of the control points i0..i3 of the pairs [b * block, (b + 1) * block) for each block
    b, turned towards its first pair's i0.

    Consecutive pairs of a ring share control points (i0 of a pair is i1 of the one before, i2 is i1 of the one
    after, i3 is i2 of the one after), and a bound is a min and a max, so a member that the block's next or
    previous pair also has is grown once: about one point a pair instead of four, the same set of points."""
    m = i1.shape[0]
    out = np.empty(((m + block - 1) // block, 8))
    for b in range(out.shape[0]):
        first = b * block
        last = min(first + block, m) - 1
        c, s = _turn(points, i0[first])
        box = (np.inf, np.inf, np.inf, -np.inf, -np.inf, -np.inf)
        for p in range(first, last + 1):
            box = _grow(box, points, i1[p], c, s)
            if p == first or i0[p] != i1[p - 1]:
                box = _grow(box, points, i0[p], c, s)
            if p == last or i2[p] != i1[p + 1]:
                box = _grow(box, points, i2[p], c, s)
            if p == last or i3[p] != i2[p + 1]:  # i2[p + 1] is grown, or is i1[p + 2]
                box = _grow(box, points, i3[p], c, s)
        _store_box(out, b, box, c, s)
    return out


@njit(cache=True, nogil=True)
def block_bounds(points, rows, i0, i1, i2, i3):
    """Bounds, lidar frame, of the points (N, 3) of each block of POINT_BLOCK of `rows` (N,) (all the rows, in
    ring order: consecutive ones are an arc of a ring): (ceil(N / POINT_BLOCK), 8); and of the control points
    i0..i3 of each block of PAIR_BLOCK pairs (consecutive pairs of a ring): (ceil(P / PAIR_BLOCK), 8). Made once
    a keyframe; each camera tests them against its view (`_box_outside`).

    A row is a box aligned with the frame turned about z towards the block's first point: (cos, sin) of that
    turn, then x', y', z lo and x', y', z hi. Turned so, the box of a short arc is thin, where the lidar frame's
    axes would give an arc at a diagonal a box as wide as it is long."""
    return _point_block_boxes(points, rows, POINT_BLOCK), _pair_block_boxes(points, i0, i1, i2, i3, PAIR_BLOCK)


@njit(cache=True, nogil=True)
def _view_halfspaces(R, t, K, width, height, margin_x, margin_y, min_depth, max_depth):
    """(6, 4) the half-spaces a . p + b >= 0, lidar frame p, that every point `_project_point` keeps lies in (up to
    rounding): u >= -mx and u < W + mx (as uw + mx w and (W + mx) w - uw), the same for v, and
    min_depth <= z < max_depth. Rows: a (3), b."""
    g = np.zeros((6, 4))  # camera frame: g[:3] . c + g[3]
    for j in range(3):
        g[0, j] = K[0, j] + margin_x * K[2, j]
        g[1, j] = (width + margin_x) * K[2, j] - K[0, j]
        g[2, j] = K[1, j] + margin_y * K[2, j]
        g[3, j] = (height + margin_y) * K[2, j] - K[1, j]
    g[4, 2] = 1.0
    g[4, 3] = -min_depth
    g[5, 2] = -1.0
    g[5, 3] = max_depth
    out = np.zeros((6, 4))
    for f in range(6):
        for j in range(3):
            out[f, j] = g[f, 0] * R[0, j] + g[f, 1] * R[1, j] + g[f, 2] * R[2, j]
        out[f, 3] = g[f, 0] * t[0] + g[f, 1] * t[1] + g[f, 2] * t[2] + g[f, 3]
    return out


@njit(cache=True, nogil=True, inline="always")
def _box_outside(box, H, overshoot):
    """True if no point of the box `box` (a `block_bounds` row) lies in one of the half-spaces H (6, 4), or,
    with `overshoot`, no Catmull-Rom point of control points in it (at most 1.125 max - 0.125 min of theirs).

    Skipping only saves work (every point that is not skipped is tested exactly), so a box is ruled out only
    by far more than the rounding of these sums and of the turned coordinates (relative 1e-7 of the terms'
    magnitude at the box's largest coordinate)."""
    c, s = box[0], box[1]
    extent = 0.0
    for j in range(6):
        extent = max(extent, abs(box[2 + j]))
    for f in range(H.shape[0]):
        ax, ay, az = H[f, 0], H[f, 1], H[f, 2]
        a = (c * ax + s * ay, c * ay - s * ax, az)  # the half-space's normal in the box's turned frame
        hi = H[f, 3]
        lo = H[f, 3]
        for j in range(3):
            x = a[j] * box[2 + j]
            y = a[j] * box[5 + j]
            hi += max(x, y)
            lo += min(x, y)
        bound = 1.125 * hi - 0.125 * lo if overshoot else hi
        if bound < -1e-7 * (abs(H[f, 3]) + (abs(ax) + abs(ay) + abs(az)) * extent):
            return True
    return False


@njit(cache=True, nogil=True, inline="always")
def _to_camera(points, i, R, t, K, width, margin_x, pc, lim):
    """Point i into the camera frame (pc[i]) with its two column margins (lim[i], float32)."""
    px, py, pz = points[i, 0], points[i, 1], points[i, 2]
    xc = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
    yc = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
    zc = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
    pc[i, 0] = xc
    pc[i, 1] = yc
    pc[i, 2] = zc
    w = K[2, 0] * xc + K[2, 1] * yc + K[2, 2] * zc
    uw = K[0, 0] * xc + K[0, 1] * yc + K[0, 2] * zc
    lim[i, 0] = np.float32(uw + margin_x * w)
    lim[i, 1] = np.float32((width + margin_x) * w - uw)


@njit(cache=True, nogil=True, error_model="numpy")
def project_densify(
    points,
    i0,
    i1,
    i2,
    i3,
    W,
    R,
    t,
    K,
    min_depth,
    width,
    height,
    margin_x,
    margin_y,
    uv_q,
    depth_q,
    max_depth,
    positions,
    point_box,
    pair_box,
    scratch,
    iscratch,
):
    """One camera: lidar-frame points (N, 3) and the Catmull-Rom points between ring pairs (i0..i3, weights
    W (k, 4)) -> camera (R, t) -> pixels (K) -> quantised. Returns uv (n, 2), depth (n,), row index (n,).

    Keeps points with camera depth in [min_depth, max_depth) whose pixel lies within the image plus the margins;
    uv are rounded to 1/uv_q px and depths to 1/depth_q m (0: exact). The projection is the devkit's arithmetic:
    K @ p, then divide by the third coordinate.

    Catmull-Rom points are affine combinations of their control points, so they are made in the camera frame from
    the transformed control points: each camera transforms the N original points once instead of all N + k * pairs
    densified ones. Output order: kept original points (row order), then kept new points (pair order, k per pair);
    new points get row index N + pair * k + j. The outputs are views of the working memory (`scratch` and
    `iscratch` when they are large enough), not copies.

    The points are in ring order (`ring_plan`: consecutive points are an arc of a ring, and so are the control
    points of consecutive pairs, which the pairs then read in sequence) and i0..i3 index them; `positions` (N,)
    is the position in `points` of each row of the keyframe's points: rows are what the outputs number and order
    the original points by. `point_box`, `pair_box`: blocks of consecutive points and of consecutive pairs with
    their bounds (`block_bounds`); blocks wholly outside the view are skipped, which changes only the work done.
    """
    n = points.shape[0]
    k = W.shape[0]
    cap = n + k * i1.shape[0]
    # working memory from the caller (float64 4 n + 3 cap, int64 cap) when big enough: fresh multi-megabyte
    # arrays for every camera come back from the allocator as new pages, which fault in on first write
    if scratch.shape[0] < 4 * n + 3 * cap:
        scratch = np.empty(4 * n + 3 * cap, dtype=np.float64)
    if iscratch.shape[0] < cap:
        iscratch = np.empty(cap, dtype=np.int64)
    pc = scratch[: 3 * n].reshape((n, 3))
    # Per point, the margins of the view's two column half-spaces (u >= -mx, u < W + mx), each linear in the
    # point's camera coordinates; kept as float32 (see the pair test below), so that they and the camera
    # coordinates stay in cache together. A point behind the camera (w < 0) fails one of them (their sum is
    # (W + 2 mx) w), so depth needs no test of its own here; the rows are left to the block test and the exact
    # test of each point: testing them per pair too skipped few more pairs and cost more than it saved (six
    # projections 5.5 ms a keyframe with the columns alone, 6.2 with all five half-spaces, side by side).
    lim = scratch[3 * n : 4 * n].view(np.float32)[: 2 * n].reshape((n, 2))
    out_uv = scratch[4 * n : 4 * n + 2 * cap].reshape((cap, 2))
    out_d = scratch[4 * n + 2 * cap : 4 * n + 3 * cap]
    out_i = iscratch[:cap]
    # Blocks of points and of pairs (`block_bounds`) wholly outside one of the view's half-spaces are skipped:
    # a camera sees a quarter of the sweep or less. A point is moved into the camera frame when its block is
    # in view or a pair in view needs it (`ready`), with the same arithmetic either way.
    H = _view_halfspaces(R, t, K, width, height, margin_x, margin_y, min_depth, max_depth)
    ready = np.zeros(n, dtype=np.uint8)
    m = 0
    for b in range(point_box.shape[0]):
        if _box_outside(point_box[b], H, False):
            continue
        for j in range(b * POINT_BLOCK, min((b + 1) * POINT_BLOCK, n)):
            _to_camera(points, j, R, t, K, width, margin_x, pc, lim)
            ready[j] = 1
    for q in range(n):  # the original points in row order
        j = positions[q]
        if ready[j] == 0:
            continue
        u, v, d, kept = _project_point(
            pc[j, 0], pc[j, 1], pc[j, 2], K, width, height, margin_x, margin_y, uv_q, depth_q, min_depth, max_depth
        )
        if kept:
            out_uv[m, 0] = u
            out_uv[m, 1] = v
            out_d[m] = d
            out_i[m] = q
            m += 1
    # A Catmull-Rom point's margin is the same combination of its control points' margins; with weights summing
    # to 1 and negative weights summing to at most 1/8 (t (1 - t) / 2), it is at most 1.125 max - 0.125 min of
    # them. Pairs failing that bound for any half-space have no point in view and are skipped without
    # interpolating. Skipping only saves work (a pair's points are each tested exactly when emitted), so the
    # float32 margins do: a pair is skipped only if the bound fails by more than their rounding (2^-24 relative).
    # Per block of pairs: the pairs that pass that test, their control points gathered (G: a row per control
    # point and coordinate, a column per pair), then their Catmull-Rom points as whole arrays: for each of the k
    # weights, one loop over the block's pairs that makes them and `_project_point`s them, which the compiler
    # vectorises (the twelve real projections 1.2-1.4x faster than a point and a test at a time); then the kept
    # ones go out in pair order.
    G = np.empty((12, PAIR_BLOCK))
    CU = np.empty(k * PAIR_BLOCK)
    CV = np.empty(k * PAIR_BLOCK)
    CD = np.empty(k * PAIR_BLOCK)
    CM = np.empty(k * PAIR_BLOCK, dtype=np.uint8)
    plist = np.empty(PAIR_BLOCK, dtype=np.int64)
    for pb in range(pair_box.shape[0]):
        if _box_outside(pair_box[pb], H, True):
            continue
        npl = 0
        for p in range(pb * PAIR_BLOCK, min((pb + 1) * PAIR_BLOCK, i1.shape[0])):
            a0, a1, a2, a3 = i0[p], i1[p], i2[p], i3[p]
            for a in (a0, a1, a2, a3):
                if ready[a] == 0:
                    _to_camera(points, a, R, t, K, width, margin_x, pc, lim)
                    ready[a] = 1
            skip = False
            for c in range(2):
                l0, l1, l2, l3 = lim[a0, c], lim[a1, c], lim[a2, c], lim[a3, c]
                hi = np.float64(max(max(l0, l1), max(l2, l3)))
                lo = np.float64(min(min(l0, l1), min(l2, l3)))
                if 1.125 * hi - 0.125 * lo < -1e-6 * (abs(hi) + abs(lo)):
                    skip = True
                    break
            if skip:
                continue
            plist[npl] = p
            for c in range(3):
                G[c, npl] = pc[a0, c]
                G[3 + c, npl] = pc[a1, c]
                G[6 + c, npl] = pc[a2, c]
                G[9 + c, npl] = pc[a3, c]
            npl += 1
        for j in range(k):
            w0, w1, w2, w3 = W[j, 0], W[j, 1], W[j, 2], W[j, 3]
            o = j * PAIR_BLOCK
            for e in range(npl):
                u, v, d, kept = _project_point(
                    w0 * G[0, e] + w1 * G[3, e] + w2 * G[6, e] + w3 * G[9, e],
                    w0 * G[1, e] + w1 * G[4, e] + w2 * G[7, e] + w3 * G[10, e],
                    w0 * G[2, e] + w1 * G[5, e] + w2 * G[8, e] + w3 * G[11, e],
                    K, width, height, margin_x, margin_y, uv_q, depth_q, min_depth, max_depth,
                )  # fmt: skip
                CU[o + e] = u
                CV[o + e] = v
                CD[o + e] = d
                CM[o + e] = 1 if kept else 0
        for e in range(npl):
            base = n + plist[e] * k
            for j in range(k):
                c = j * PAIR_BLOCK + e
                if CM[c]:
                    out_uv[m, 0] = CU[c]
                    out_uv[m, 1] = CV[c]
                    out_d[m] = CD[c]
                    out_i[m] = base + j
                    m += 1
    return out_uv[:m], out_d[:m], out_i[:m]


@njit(cache=True, nogil=True)
def project_densify_splat_into(
    points,
    i0,
    i1,
    i2,
    i3,
    W,
    R,
    t,
    K,
    min_depth,
    width,
    height,
    margin_x,
    margin_y,
    sx,
    sy,
    mode,
    uv_q,
    depth_q,
    max_depth,
    positions,
    point_box,
    pair_box,
    acc,
    tiles,
    out,
    table,
    scratch,
    iscratch,
):
    """`project_densify` (points in ring order with their `positions`, the blocks `point_box`, `pair_box` of
    `block_bounds` and the working memory `scratch`, `iscratch`), then `splat_into` the map `out` (H * W float32 zeros) with the accumulator
    `acc`, the tile list `tiles` and the weights `table` (see `splat_into`). Returns uv, depth, row index (as `project_densify`) and
    the number of tiles written (tiles[:n])."""
    uv, d, idx = project_densify(
        points, i0, i1, i2, i3, W, R, t, K, min_depth, width, height, margin_x, margin_y, uv_q, depth_q, max_depth,
        positions, point_box, pair_box, scratch, iscratch,
    )  # fmt: skip
    nt = splat_into(uv[:, 0], uv[:, 1], d, width, height, sx, sy, mode, acc, tiles, out, table)
    return uv, d, idx, nt


@njit(cache=True, nogil=True)
def project_densify_splat(
    points,
    i0,
    i1,
    i2,
    i3,
    W,
    R,
    t,
    K,
    min_depth,
    width,
    height,
    margin_x,
    margin_y,
    sx,
    sy,
    mode,
    uv_q,
    depth_q,
    max_depth,
    acc_w,
    out,
):
    """`project_densify_splat_into` with fresh accumulators; `acc_w` (H * W float32) is unused, kept for the
    signature. Returns uv, depth and row index of the kept points."""
    acc = np.zeros(accumulator_size(width, height), dtype=np.float32)
    tiles = np.empty(tiles_size(width, height), dtype=np.int32)
    rows = np.arange(points.shape[0])
    point_box, pair_box = block_bounds(points, rows, i0, i1, i2, i3)
    uv, d, idx, _ = project_densify_splat_into(
        points,
        i0,
        i1,
        i2,
        i3,
        W,
        R,
        t,
        K,
        min_depth,
        width,
        height,
        margin_x,
        margin_y,
        sx,
        sy,
        mode,
        uv_q,
        depth_q,
        max_depth,
        rows,
        point_box,
        pair_box,
        acc,
        tiles,
        out,
        no_table(),
        np.empty(0, dtype=np.float64),
        np.empty(0, dtype=np.int64),
    )
    return uv, d, idx


@njit(cache=True, nogil=True, inline="always")
def _border_chord(pts, valid, i, axis, value, span):
    """(lo, hi) of the chord of set i's hull along the image border pts[..., axis] = value, clipped to
    [0, span]: the crossings of every segment between two valid points (and of each point with itself) with it.
    Empty if lo > hi."""
    other = 1 - axis
    k = valid.shape[1]
    t_min = np.inf
    t_max = -np.inf
    for j1 in range(k):
        if not valid[i, j1]:
            continue
        for j2 in range(j1, k):
            if not valid[i, j2]:
                continue
            a, b = pts[i, j1], pts[i, j2]
            da = a[axis] - value
            db = b[axis] - value
            if not da * db <= 0:
                continue
            denom = a[axis] - b[axis]
            if abs(denom) > 0:  # crosses the line once
                c = a[other] + (da / denom) * (b[other] - a[other])
                t_min = min(t_min, c)
                t_max = max(t_max, c)
            else:  # lies on the line (or is one point on it): both ends
                t_min = min(t_min, min(a[other], b[other]))
                t_max = max(t_max, max(a[other], b[other]))
    return max(t_min, 0.0), min(t_max, span)


@njit(cache=True, nogil=True)
def image_bounds(points_uv, valid, width, height):
    """`geometry.boxes2d.convex_bounds_in_image` (boxes_xyxy (M, 4), ok (M,)) of point sets (M, k, 2) with
    `valid` (M, k) in images width (M,) x height (M,), compiled: the same arithmetic, one set at a time.

    A set whose valid points all lie in the image has their bounds (its hull is inside); a set wholly beyond one
    image border misses it; only the sets that straddle a border take the chords of their hull along the
    borders."""
    m, k = valid.shape
    boxes = np.zeros((m, 4))
    ok = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        w, h = width[i], height[i]
        n_valid = 0
        n_inside = 0
        beyond = np.zeros(4, dtype=np.int64)
        lo_u, lo_v, hi_u, hi_v = np.inf, np.inf, -np.inf, -np.inf
        for j in range(k):
            if not valid[i, j]:
                continue
            u, v = points_uv[i, j, 0], points_uv[i, j, 1]
            n_valid += 1
            if u >= 0 and u <= w and v >= 0 and v <= h:
                n_inside += 1
                lo_u, lo_v, hi_u, hi_v = min(lo_u, u), min(lo_v, v), max(hi_u, u), max(hi_v, v)
            beyond[0] += u < 0
            beyond[1] += u > w
            beyond[2] += v < 0
            beyond[3] += v > h
        if n_valid == 0 or (beyond == n_valid).any():
            continue
        if n_inside < n_valid:
            for axis, value, span in ((0, 0.0, h), (0, w, h), (1, 0.0, w), (1, h, w)):
                t_min, t_max = _border_chord(points_uv, valid, i, axis, value, span)
                if t_max >= t_min:
                    if axis == 0:
                        lo_u, hi_u = min(lo_u, value), max(hi_u, value)
                        lo_v, hi_v = min(lo_v, t_min), max(hi_v, t_max)
                    else:
                        lo_v, hi_v = min(lo_v, value), max(hi_v, value)
                        lo_u, hi_u = min(lo_u, t_min), max(hi_u, t_max)
            if not (np.isfinite(lo_u) and np.isfinite(lo_v)):
                continue
        boxes[i, 0], boxes[i, 1], boxes[i, 2], boxes[i, 3] = lo_u, lo_v, hi_u, hi_v
        ok[i] = True
    return boxes, ok


VIEW_BLOCK = 32  # a view's points (consecutive ones: an arc of a ring, or one firing) bounded together


@njit(cache=True, nogil=True)
def visible_fractions(uv, depth, boxes, near_z, margin, ok):
    """Per box (M, 4 xyxy): the share of the points uv (n, 2) pixels, depth (n,) inside it not nearer than
    near_z - margin; 0 with no points (or where not `ok`).

    A view's consecutive points are neighbours in the image (an arc of a ring, or one firing), so a box meets
    the pixel bounds of few blocks of VIEW_BLOCK of them (~4 % here); it counts over those blocks only. A block
    is skipped only when its bounds lie strictly outside the box, so the counts are those of testing every
    point. Within a block the tests are summed as integers, without a branch (a branch per point and box
    mispredicted most of the time), over a fixed VIEW_BLOCK points (NaN padding never counts): the compiler
    vectorises a loop of known length, where one of variable length ran ~10x slower a point."""
    m = boxes.shape[0]
    n = uv.shape[0]
    nb = (n + VIEW_BLOCK - 1) // VIEW_BLOCK
    u = np.empty(nb * VIEW_BLOCK)
    v = np.empty(nb * VIEW_BLOCK)
    d = np.empty(nb * VIEW_BLOCK)
    u[n:] = np.nan
    v[n:] = np.nan
    d[n:] = 0.0
    bounds = np.empty((nb, 4))  # u lo, v lo, u hi, v hi
    for k in range(nb):
        u_lo = v_lo = np.inf
        u_hi = v_hi = -np.inf
        for i in range(k * VIEW_BLOCK, min((k + 1) * VIEW_BLOCK, n)):
            x, y = uv[i, 0], uv[i, 1]
            u[i] = x
            v[i] = y
            d[i] = depth[i]
            u_lo, u_hi, v_lo, v_hi = min(u_lo, x), max(u_hi, x), min(v_lo, y), max(v_hi, y)
        bounds[k, 0], bounds[k, 1], bounds[k, 2], bounds[k, 3] = u_lo, v_lo, u_hi, v_hi
    out = np.zeros(m)
    for j in range(m):
        if not ok[j]:
            continue
        x1, y1, x2, y2 = boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3]
        near = near_z[j] - margin
        inside = 0
        visible = 0
        for k in range(nb):
            if (bounds[k, 2] < x1) | (bounds[k, 0] > x2) | (bounds[k, 3] < y1) | (bounds[k, 1] > y2):
                continue  # one branch, rarely taken
            a = k * VIEW_BLOCK
            ub, vb, db = u[a : a + VIEW_BLOCK], v[a : a + VIEW_BLOCK], d[a : a + VIEW_BLOCK]
            for i in range(VIEW_BLOCK):
                hit = np.int64((x1 <= ub[i]) & (ub[i] <= x2) & (y1 <= vb[i]) & (vb[i] <= y2))
                inside += hit
                visible += hit & np.int64(db[i] >= near)
        if inside > 0:
            out[j] = visible / inside
    return out


@njit(cache=True, nogil=True, inline="always")
def _before(a, x, y):
    """Row x sorts before row y: by a, ties by row."""
    return a[x] < a[y] or (a[x] == a[y] and x < y)


@njit(cache=True, nogil=True, inline="always")
def _bucket(x, lo, scale, n):
    """Bucket of value x among n buckets over [lo, lo + (n - 1) / scale]: monotone in x."""
    return min(max(int((x - lo) * scale), 0), n - 1)


@njit(cache=True, nogil=True)
def _sort_group(seg, a, work, count):
    """Sort the rows `seg` (ascending) in place by (a, row): a counting sort into as many buckets as rows over
    the range of a (a bucket is a monotone function of a, so the buckets are in order and each keeps its rows
    ascending), then a sort of each bucket: an insertion sort for the few rows a bucket holds when a is spread
    out (a lidar ring's azimuths), numpy's stable merge sort for a crowded one."""
    n = seg.shape[0]
    if n < 2:
        return
    lo = np.inf
    hi = -np.inf
    for s in range(n):
        lo = min(lo, a[seg[s]])
        hi = max(hi, a[seg[s]])
    scale = (n - 1) / (hi - lo) if hi > lo else 0.0
    count[: n + 1] = 0
    for s in range(n):
        count[_bucket(a[seg[s]], lo, scale, n) + 1] += 1
    for b in range(n):
        count[b + 1] += count[b]
    for s in range(n):
        b = _bucket(a[seg[s]], lo, scale, n)
        work[count[b]] = seg[s]
        count[b] += 1
    # count[b] is now the end of bucket b, and the start of bucket b + 1
    start = 0
    for b in range(n):
        end = count[b]
        if end - start > 32:
            part = work[start:end]
            o = np.argsort(a[part], kind="mergesort")
            for k in range(end - start):
                seg[start + k] = part[o[k]]
        else:
            for s in range(start, end):
                x = work[s]
                j = s
                while j > start and _before(a, x, seg[j - 1]):
                    seg[j] = seg[j - 1]
                    j -= 1
                seg[j] = x
        start = end


@njit(cache=True, nogil=True)
def ring_order(g, a):
    """Rows sorted by (g, a), ties in row order: `np.lexsort((a, g))` for integer groups g (N,) and finite
    a (N,), as a counting sort by group, then a sort of each group by a that is linear for azimuths (see
    `_sort_group`; a lidar ring's azimuths are spread over a full turn)."""
    n = g.shape[0]
    out = np.empty(n, dtype=np.int64)
    if n == 0:
        return out
    lo = g.min()
    cnt = np.zeros(g.max() - lo + 2, dtype=np.int64)
    for i in range(n):
        cnt[g[i] - lo + 1] += 1
    for b in range(1, cnt.shape[0]):
        cnt[b] += cnt[b - 1]
    start = cnt.copy()
    for i in range(n):
        b = g[i] - lo
        out[cnt[b]] = i
        cnt[b] += 1
    work = np.empty(n, dtype=np.int64)
    count = np.empty(n + 1, dtype=np.int64)
    for b in range(start.shape[0] - 1):
        s, e = start[b], start[b + 1]
        _sort_group(out[s:e], a, work, count)
    return out


@njit(cache=True, nogil=True)
def clean_points(raw):
    """The rows of raw (N, C >= 3) points (float32 or float64) that are finite with range sqrt(x^2 + y^2 + z^2)
    >= 0.1 m, copied as float64 (N', C), in one pass, with what `ring_column_usable` needs of column 4 of the
    kept rows (C >= 5): (rows, all whole, min, max)."""
    n, c = raw.shape
    out = np.empty((n, c), dtype=np.float64)
    m = 0
    whole = True
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        ok = True
        for j in range(c):
            if not np.isfinite(np.float64(raw[i, j])):
                ok = False
                break
        x, y, z = np.float64(raw[i, 0]), np.float64(raw[i, 1]), np.float64(raw[i, 2])
        if not (ok and np.sqrt(x * x + y * y + z * z) >= 0.1):
            continue
        for j in range(c):
            out[m, j] = raw[i, j]
        if c >= 5:
            r = out[m, 4]
            whole = whole and r == np.floor(r)
            lo = min(lo, r)
            hi = max(hi, r)
        m += 1
    return out[:m], whole, lo, hi


@njit(cache=True, nogil=True)
def ring_pairs(r, a, g, nominal, max_gap):
    """Control points of every bridged pair along rings sorted by (group g, azimuth a), ranges r.

    Returns (i0, i1, i2, i3) int64 arrays of sorted-order rows: the pair (i1, i2) and its neighbours; a pair is
    bridged if its azimuth gap is in (0, 2.5 * nominal] and its ranges differ by at most max_gap; each ring closes
    across +-pi; a neighbour across a range jump is replaced by the pair's own end.
    """
    n = r.shape[0]
    starts = np.empty(n, dtype=np.int64)
    ends = np.empty(n, dtype=np.int64)
    s = 0
    for i in range(n):
        if i == n - 1 or g[i + 1] != g[i]:
            for j in range(s, i + 1):
                starts[j] = s
                ends[j] = i
            s = i + 1
    out = np.empty((4, n), dtype=np.int64)
    m = 0
    for i1 in range(n):
        last = i1 == ends[i1]
        i2 = starts[i1] if last else i1 + 1
        if i2 == i1:
            continue
        gap = a[i2] + 2.0 * np.pi - a[i1] if last else a[i2] - a[i1]
        if gap <= 0.0 or gap > 2.5 * nominal or abs(r[i1] - r[i2]) > max_gap:
            continue
        i0 = ends[i1] if i1 == starts[i1] else i1 - 1
        i3 = starts[i2] if i2 == ends[i2] else i2 + 1
        if abs(r[i0] - r[i1]) > max_gap:
            i0 = i1
        if abs(r[i3] - r[i2]) > max_gap:
            i3 = i2
        out[0, m] = i0
        out[1, m] = i1
        out[2, m] = i2
        out[3, m] = i3
        m += 1
    return out[0, :m].copy(), out[1, :m].copy(), out[2, :m].copy(), out[3, :m].copy()


@njit(cache=True, nogil=True)
def positive_median(values):
    """`np.median` of `values` (n >= 1,) float64, all positive and finite, bit for bit: the middle value, or
    (a + b) / 2 of the two middle ones, as numba and numpy compute it.

    A radix select on the bits (positive doubles order as their int64 bits do), 12 bits a pass over the values
    that share the bits above the middle ones, so the work falls with each pass: 0.24 ms for 34k azimuth steps,
    where numba's `np.median` (a quickselect) took 0.68 (`ring_plan` 1.04-1.06x, paired)."""
    n = values.shape[0]
    lo_rank = (n - 1) >> 1  # the two middle ranks (equal when n is odd), relative to the candidates below
    hi_rank = n >> 1
    cand = values.view(np.int64).copy()
    count = np.zeros(4096, dtype=np.int64)
    m = n
    for shift in (52, 40, 28, 16, 4, 0):
        count[:] = 0
        for i in range(m):
            count[(cand[i] >> shift) & 4095] += 1
        b_lo = 0
        while lo_rank >= count[b_lo]:
            lo_rank -= count[b_lo]
            hi_rank -= count[b_lo]
            b_lo += 1
        if hi_rank >= count[b_lo]:
            # the two middle values are in different buckets: the largest of the one, the smallest of the next
            b_hi = b_lo + 1
            while count[b_hi] == 0:
                b_hi += 1
            lo = np.int64(-1)
            hi = np.int64(0x7FFFFFFFFFFFFFFF)
            for i in range(m):
                b = (cand[i] >> shift) & 4095
                if b == b_lo:
                    lo = max(lo, cand[i])
                elif b == b_hi:
                    hi = min(hi, cand[i])
            pair = np.array([lo, hi], dtype=np.int64).view(np.float64)
            return (pair[0] + pair[1]) / 2
        kept = 0
        for i in range(m):
            if (cand[i] >> shift) & 4095 == b_lo:
                cand[kept] = cand[i]
                kept += 1
        m = kept
    # every candidate left has the same bits: both middle values are that one
    x = cand[:1].view(np.float64)[0]
    return (x + x) / 2 if n % 2 == 0 else x


@njit(cache=True, nogil=True)
def ring_plan(xyz, groups, az, max_gap):
    """`ring_pairs` for points xyz (N, 3) with ring groups (N,) int64 and azimuths az (N,), in ring order: (the
    row at each ring position (`ring_order`), the ring position of each row, the points in ring order (N, 3),
    the ring positions i0, i1, i2, i3 of every bridged pair, and `block_bounds` of the points in ring order and
    of the pairs). Sorts by (group, azimuth), takes the rings' nominal step as the median of the positive steps
    within rings, all in one compiled pass (`densify`).

    The projection reads the points in ring order (`project_densify`): a pair's control points are neighbours
    there, where in the file's order a ring's consecutive returns are a whole firing of every ring apart."""
    n = xyz.shape[0]
    order = ring_order(groups, az)
    positions = np.empty(n, dtype=np.int64)
    g = np.empty(n, dtype=np.int64)
    a = np.empty(n, dtype=np.float64)
    r = np.empty(n, dtype=np.float64)
    xs = np.empty((n, 3), dtype=np.float64)
    for s in range(n):
        i = order[s]
        positions[i] = s
        g[s] = groups[i]
        a[s] = az[i]
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        xs[s, 0] = x
        xs[s, 1] = y
        xs[s, 2] = z
        r[s] = np.sqrt(x * x + y * y + z * z)
    steps = np.empty(max(n - 1, 0), dtype=np.float64)
    m = 0
    for s in range(n - 1):
        d = a[s + 1] - a[s]
        if g[s + 1] == g[s] and d > 0:
            steps[m] = d
            m += 1
    if m == 0:  # no ring has two returns at distinct azimuths: nothing to bridge
        p0 = p1 = p2 = p3 = np.zeros(0, dtype=np.int64)
    else:
        nominal = positive_median(steps[:m])  # the rings' typical angular step, robust to gaps
        p0, p1, p2, p3 = ring_pairs(r, a, g, nominal, max_gap)
    point_box, pair_box = block_bounds(xs, np.arange(n), p0, p1, p2, p3)
    return order, positions, xs, p0, p1, p2, p3, point_box, pair_box


@njit(cache=True, nogil=True, inline="always")
def _in_box(points, i, b, p1, axes, sq, centre, r2):
    """points[i] passes box b's bounding-sphere test and the devkit's corner-vector test."""
    dx = points[i, 0] - centre[b, 0]
    dy = points[i, 1] - centre[b, 1]
    dz = points[i, 2] - centre[b, 2]
    if dx * dx + dy * dy + dz * dz > r2:
        return False
    vx = points[i, 0] - p1[b, 0]
    vy = points[i, 1] - p1[b, 1]
    vz = points[i, 2] - p1[b, 2]
    for e in range(3):
        proj = axes[b, e, 0] * vx + axes[b, e, 1] * vy + axes[b, e, 2] * vz
        if proj < 0.0 or proj > sq[b, e]:
            return False
    return True


STRIPS_PER_POINT = 1 / 16  # points are bucketed into strips of x, about 16 points a strip


@njit(cache=True, nogil=True)
def count_points_in_boxes(points, p1, axes, sq, centre, radius, rows):
    """Per box: how many of points[rows] pass the devkit's corner-vector test (see geometry.points_in_boxes).

    The rows are bucketed into strips of x (a counting sort), so a box tests only the strips its bounding sphere
    meets, widened by far more than the rounding of its x range: a superset of the points that can pass, each
    tested exactly, so the counts are those of testing every point."""
    m = p1.shape[0]
    n = rows.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    if m == 0 or n == 0:
        return counts
    lo = np.inf
    hi = -np.inf
    for ii in range(n):
        x = points[rows[ii], 0]
        lo = min(lo, x)
        hi = max(hi, x)
    ns = max(1, int(n * STRIPS_PER_POINT))
    scale = ns / (hi - lo) if hi > lo else 0.0
    start = np.zeros(ns + 1, dtype=np.int64)
    for ii in range(n):
        start[_bucket(points[rows[ii], 0], lo, scale, ns) + 1] += 1
    for k in range(ns):
        start[k + 1] += start[k]
    fill = start[:ns].copy()
    by_strip = np.empty(n, dtype=np.int64)
    for ii in range(n):
        k = _bucket(points[rows[ii], 0], lo, scale, ns)
        by_strip[fill[k]] = rows[ii]
        fill[k] += 1
    for b in range(m):
        r = radius[b]
        pad = r + 1e-6 * (abs(centre[b, 0]) + r) + 1e-9
        x_lo = centre[b, 0] - pad
        x_hi = centre[b, 0] + pad
        if np.isnan(x_lo) or np.isnan(x_hi):  # every point, as testing them all would (NaN compares false)
            sa, sb = 0, ns - 1
        elif x_hi < lo or x_lo > hi:
            continue
        else:
            sa = _bucket(max(x_lo, lo), lo, scale, ns)
            sb = _bucket(min(x_hi, hi), lo, scale, ns)
        r2 = r * r
        for ii in range(start[sa], start[sb + 1]):
            if _in_box(points, by_strip[ii], b, p1, axes, sq, centre, r2):
                counts[b] += 1
    return counts


@njit(cache=True, nogil=True)
def measure_seen_boxes(
    points, p1, axes, sq, centre, radius, uvs, depths, indexes, n_orig, camera, box, xyxy, near_z, margin
):
    """`count_points_in_boxes` and `visible_fractions` of every seen (camera, box) pair, in one call.

    points (N, 3) and the boxes' test data (`_box_test`, M boxes) in the lidar frame; per camera c (tuples of C
    arrays): the view's points' pixels uvs[c] (n, 2), depths[c] (n,) and point rows indexes[c] (n,), ascending
    (rows < n_orig are original points, the ones counted in boxes); the pairs (camera (S,) ascending, box (S,))
    with the boxes' image bounds xyxy (C, M, 4) and nearest depths near_z (C, M). Returns counts (S,) int64 and
    fractions (S,) float64 in pair order."""
    s = camera.shape[0]
    counts = np.zeros(s, dtype=np.int64)
    fractions = np.zeros(s)
    a = 0
    while a < s:
        c = camera[a]
        e = a
        while e < s and camera[e] == c:
            e += 1
        seen = box[a:e]
        index = indexes[c]
        rows = index[: np.searchsorted(index, n_orig)]
        counts[a:e] = count_points_in_boxes(points, p1[seen], axes[seen], sq[seen], centre[seen], radius[seen], rows)
        fractions[a:e] = visible_fractions(
            uvs[c], depths[c], xyxy[c][seen], near_z[c][seen], margin, np.ones(e - a, dtype=np.bool_)
        )
        a = e
    return counts, fractions
