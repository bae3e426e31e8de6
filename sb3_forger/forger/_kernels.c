/*
 * Compiled kernels of sb3_forger.forger: the sum tree's search and updates (sum_tree.SumTree) and the
 * n-step window reader of the transition store (transition_store.PrioritizedTransitionStore.gather).
 *
 * Only the Python C API and the buffer protocol are used (no numpy headers), so the module builds with a
 * C compiler and the Python headers alone and works with any numpy version: numpy arrays are received as
 * Py_buffer views and read or modified in place.
 *
 * Tree layout
 * -----------
 * A tree over ``capacity`` leaves with ``B`` (= branching) children per inner node has levels
 * d = 0 .. L-1: level 0 are the leaves, level L-1 is the root (a single node).  Level d holds size[d] real
 * nodes with
 *
 *     size[0] = capacity,    size[d + 1] = ceil(size[d] / B),    size[L - 1] = 1.
 *
 * Every level except the root is padded with zeros to a whole number of sibling groups, padded[d] =
 * ceil(size[d] / B) * B entries, so that the children of node j of level d + 1 are always the B
 * consecutive entries level_d[j * B .. j * B + B - 1].  All levels are stored back to back in one
 * contiguous float64 array, leaves first:
 *
 *     tree = [ level 0 (padded[0]) | level 1 (padded[1]) | ... | root (1) ]
 *
 * The layout is fully determined by (capacity, branching), so it is recomputed on every call and the
 * length of the array is checked against it before anything is read or written.
 *
 * Summation order
 * ---------------
 * An inner node is always recomputed from its B children (never updated by a delta), with exactly the
 * pairwise summation that numpy uses for ``ndarray.sum`` along a contiguous axis.  This keeps the compiled
 * and the numpy implementations bit-for-bit identical, so they also return identical search results.
 *
 * Search and the clamp rule
 * -------------------------
 * A query value v descends from the root.  At each node the inclusive prefix sums of its B children are
 * formed left to right, the child chosen is the number of prefix sums <= v (the first child whose prefix
 * sum exceeds v), v is reduced by the mass to the left of that child, and the walk moves down.  The choice
 * is clamped in two ways:
 *   - to B - 1, and then the resulting node index to the last real node of its level, so the walk never
 *     enters the zero padding (this happens for v >= total or when rounding pushes v past the real nodes);
 *   - when the leaf reached this way has priority <= 0 (rounding left v just past the last non-empty
 *     child), the query is searched again with the choice at every level also clamped to the last child
 *     with a positive sum, so it ends on the last non-empty leaf of the subtree it was heading for.
 * All of this follows the numpy implementation operation for operation.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdint.h>

/* With B >= 2 every level at least halves, so 64 levels cover any Py_ssize_t capacity. */
#define MAX_LEVELS 66

/* Index buffers up to this size use a stack scratch array instead of a heap allocation. */
#define STACK_SCRATCH 512

typedef struct {
    int n_levels;
    Py_ssize_t offset[MAX_LEVELS + 1]; /* start of level d in the flat array; offset[n_levels] = total length */
    Py_ssize_t last[MAX_LEVELS];       /* index of the last real (unpadded) node of level d */
} Layout;

/* ------------------------------------------------------------------------------------------- layout */

/* Fill ``lay`` for (capacity, branching) and check that the flat tree buffer has the matching length. */
static int
compute_layout(Py_ssize_t capacity, Py_ssize_t branching, Py_ssize_t tree_len, Layout *lay)
{
    Py_ssize_t size = capacity, offset = 0;
    int d = 0;

    if (capacity < 1) {
        PyErr_Format(PyExc_ValueError, "sum tree capacity must be at least 1, got %zd", capacity);
        return -1;
    }
    if (branching < 2) {
        PyErr_Format(PyExc_ValueError, "sum tree branching must be at least 2, got %zd", branching);
        return -1;
    }
    for (;;) {
        Py_ssize_t padded;
        if (d >= MAX_LEVELS) {
            PyErr_SetString(PyExc_ValueError, "sum tree has too many levels");
            return -1;
        }
        lay->offset[d] = offset;
        lay->last[d] = size - 1;
        if (size == 1) {
            padded = 1; /* the root is not padded */
        }
        else {
            Py_ssize_t groups = (size - 1) / branching + 1;
            if (groups > PY_SSIZE_T_MAX / branching) {
                PyErr_SetString(PyExc_OverflowError, "sum tree size overflows");
                return -1;
            }
            padded = groups * branching;
        }
        if (offset > PY_SSIZE_T_MAX - padded) {
            PyErr_SetString(PyExc_OverflowError, "sum tree size overflows");
            return -1;
        }
        offset += padded;
        d++;
        if (size == 1) {
            break;
        }
        size = (size - 1) / branching + 1;
    }
    lay->n_levels = d;
    lay->offset[d] = offset;
    if (tree_len != offset) {
        PyErr_Format(PyExc_ValueError,
                     "sum tree buffer has %zd float64 entries, expected %zd for capacity %zd and branching %zd",
                     tree_len, offset, capacity, branching);
        return -1;
    }
    return 0;
}

/* -------------------------------------------------------------------------------------- buffer checks */

enum { KIND_FLOAT64, KIND_INT64, KIND_FLOAT32, KIND_BOOL };

static const char *const KIND_NAMES[] = {"float64", "int64", "float32", "bool"};
static const Py_ssize_t KIND_ITEMSIZE[] = {8, 8, 4, 1};

/*
 * Whether a struct-module format string describes one native item of the kind: float64 ('d'), signed
 * 64-bit integer ('q', or 'l' where long has 8 bytes), float32 ('f') or numpy's bool ('?'); the item size
 * is checked separately.  A byte-order prefix is accepted when it means the native order.
 */
static int
format_matches(const char *format, int kind)
{
    if (format == NULL) {
        return 0; /* unsigned bytes */
    }
    if (*format == '@' || *format == '=') {
        format++;
    }
#if PY_LITTLE_ENDIAN
    else if (*format == '<') {
        format++;
    }
#else
    else if (*format == '>' || *format == '!') {
        format++;
    }
#endif
    if (format[0] == '\0' || format[1] != '\0') {
        return 0;
    }
    switch (kind) {
    case KIND_FLOAT64:
        return format[0] == 'd';
    case KIND_FLOAT32:
        return format[0] == 'f';
    case KIND_BOOL:
        return format[0] == '?';
    default:
        return format[0] == 'q' || format[0] == 'l';
    }
}

/*
 * Acquire a C-contiguous buffer of items of the given kind.  The format is requested (PyBUF_FORMAT) so
 * that the dtype can be checked: a plain ``y*`` / ``w*`` buffer carries no format.
 */
static int
acquire(PyObject *obj, Py_buffer *view, int kind, int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);

    if (!PyObject_CheckBuffer(obj)) {
        PyErr_Format(PyExc_TypeError, "expected a contiguous %s array, got %.200s", KIND_NAMES[kind],
                     Py_TYPE(obj)->tp_name);
        return 0;
    }
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        return 0;
    }
    if (view->itemsize != KIND_ITEMSIZE[kind] || !format_matches(view->format, kind)) {
        PyErr_Format(PyExc_TypeError, "expected a %s buffer, got format '%s' with %zd-byte items", KIND_NAMES[kind],
                     view->format ? view->format : "B", view->itemsize);
        PyBuffer_Release(view);
        return 0;
    }
    return Py_CLEANUP_SUPPORTED;
}

/* PyArg_ParseTuple "O&" converters; called again with obj == NULL to release after a later parse error. */
#define DEFINE_CONVERTER(name, kind, writable)                                                             \
    static int name(PyObject *obj, void *address)                                                         \
    {                                                                                                      \
        if (obj == NULL) {                                                                                 \
            PyBuffer_Release((Py_buffer *)address);                                                        \
            return 1;                                                                                      \
        }                                                                                                  \
        return acquire(obj, (Py_buffer *)address, kind, writable);                                         \
    }

DEFINE_CONVERTER(float64_in, KIND_FLOAT64, 0)
DEFINE_CONVERTER(float64_inout, KIND_FLOAT64, 1)
DEFINE_CONVERTER(int64_in, KIND_INT64, 0)
DEFINE_CONVERTER(int64_out, KIND_INT64, 1)
DEFINE_CONVERTER(float32_in, KIND_FLOAT32, 0)
DEFINE_CONVERTER(float32_out, KIND_FLOAT32, 1)
DEFINE_CONVERTER(bool_in, KIND_BOOL, 0)

#define N_ITEMS(view) ((view).len / (view).itemsize)

/* ------------------------------------------------------------------------------------------ kernels */

/*
 * Sum of n consecutive doubles in numpy's pairwise order: below 8 items a plain running sum; up to 128
 * items eight interleaved partial sums combined as a balanced tree, then the leftover items; above that
 * the range is split in two (the first half a multiple of 8 long) and both halves summed recursively.
 */
static double
pairwise_sum(const double *a, Py_ssize_t n)
{
    if (n < 8) {
        double res = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) {
            res += a[i];
        }
        return res;
    }
    if (n <= 128) {
        double r[8], res;
        Py_ssize_t i;
        for (int k = 0; k < 8; k++) {
            r[k] = a[k];
        }
        for (i = 8; i < n - (n % 8); i += 8) {
            for (int k = 0; k < 8; k++) {
                r[k] += a[i + k];
            }
        }
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) {
            res += a[i];
        }
        return res;
    }
    else {
        Py_ssize_t n2 = n / 2;
        n2 -= n2 % 8;
        return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
    }
}

/* The value of an inner node from its children (+ 0.0 as numpy's reduction starts at 0.0: a -0.0 sum becomes 0.0). */
static inline double
node_sum(const double *children, Py_ssize_t branching)
{
    return 0.0 + pairwise_sum(children, branching);
}

/*
 * One level of the search for the value *v at a node whose children are row[0 .. B-1]: returns the child
 * chosen and subtracts from *v the mass to its left.  With avoid_empty the choice is also clamped between
 * the first and the last child with a positive sum, and *v is kept non-negative.  This is the general form, used for
 * the careful second search; choose_child below is the fast path of the first one.
 */
static Py_ssize_t
choose_child_general(const double *row, Py_ssize_t branching, double *v, int avoid_empty)
{
    Py_ssize_t count, limit, choice, j;
    double prefix;

    /* count the inclusive prefix sums <= v (all of them: exact even when children are negative or NaN) */
    prefix = row[0];
    count = (prefix <= *v);
    for (j = 1; j < branching; j++) {
        prefix += row[j];
        count += (prefix <= *v);
    }

    limit = branching - 1;
    choice = count < limit ? count : limit;
    if (avoid_empty) {
        /* only children with mass: rounding can leave the value just outside them on either side */
        Py_ssize_t first = 0, last = branching - 1;
        for (j = branching - 1; j >= 0; j--) {
            if (row[j] > 0.0) {
                last = j;
                break;
            }
        }
        for (j = 0; j < branching; j++) {
            if (row[j] > 0.0) {
                first = j;
                break;
            }
        }
        if (choice > last) {
            choice = last;
        }
        if (choice < first) {
            choice = first;
        }
    }

    /* mass left of the chosen child, formed as numpy forms it: inclusive prefix sum minus the child */
    prefix = row[0];
    for (j = 1; j <= choice; j++) {
        prefix += row[j];
    }
    *v -= prefix - row[choice];
    if (avoid_empty && *v < 0.0) {
        *v = 0.0;
    }
    return choice;
}

/* Rows up to this many children are searched by the branch-free choose_child. */
#define FAST_BRANCHING 64

/*
 * The same result as choose_child_general(row, B, v, 0), without data-dependent branches: the prefix sums
 * are kept, so the mass left of the chosen child needs no second pass, and the searches of a block can
 * overlap in the processor.  Rows wider than FAST_BRANCHING go the general way.
 */
static inline Py_ssize_t
choose_child(const double *row, Py_ssize_t branching, double *v)
{
    double prefix[FAST_BRANCHING];
    const double value = *v;
    Py_ssize_t count = 0, choice;

    if (branching > FAST_BRANCHING) {
        return choose_child_general(row, branching, v, 0);
    }
    prefix[0] = row[0];
    for (Py_ssize_t j = 1; j < branching; j++) {
        prefix[j] = prefix[j - 1] + row[j];
    }
    /* all of them, as in the general form */
    for (Py_ssize_t j = 0; j < branching; j++) {
        count += prefix[j] <= value;
    }
    choice = count < branching - 1 ? count : branching - 1;
    *v = value - (prefix[choice] - row[choice]);
    return choice;
}

/*
 * The careful second search of a value: one root-to-leaf descent that also clamps the choice at every
 * level between the first and the last child with a positive sum, and the node to the last real node of its level.
 */
static Py_ssize_t
descend_careful(const double *tree, const Layout *lay, Py_ssize_t branching, double v)
{
    Py_ssize_t node = 0;

    for (int d = lay->n_levels - 2; d >= 0; d--) {
        const double *row = tree + lay->offset[d] + node * branching;
        node = node * branching + choose_child_general(row, branching, &v, 1);
        if (node > lay->last[d]) {
            node = lay->last[d];
        }
    }
    return node;
}

#if defined(__GNUC__) || defined(__clang__)
#define PREFETCH(address) __builtin_prefetch((address), 0, 3)
#else
#define PREFETCH(address) ((void)(address))
#endif

/* Queries are searched in blocks, level by level, so the memory accesses of a block overlap. */
#define FIND_BLOCK 64

/* Ask for the first cache lines (at most 4) of a row of children, so the searches of a block wait together. */
static inline void
prefetch_row(const double *row, Py_ssize_t branching)
{
    Py_ssize_t span = branching < 32 ? branching : 32;
    for (Py_ssize_t k = 0; k < span; k += 8) {
        PREFETCH(row + k);
    }
    PREFETCH(row + span - 1);
}

/*
 * Search n <= FIND_BLOCK values: the first descent of all of them, level by level, clamping every node to
 * the last real node of its level (so the padding is never entered); then the careful second descent for
 * those that ended on a leaf with priority <= 0.
 */
static void
find_block(const double *tree, const Layout *lay, Py_ssize_t branching, const double *values, int64_t *out,
           Py_ssize_t n)
{
    double remaining[FIND_BLOCK];
    Py_ssize_t nodes[FIND_BLOCK];

    for (Py_ssize_t i = 0; i < n; i++) {
        remaining[i] = values[i];
        nodes[i] = 0;
    }
    for (int d = lay->n_levels - 2; d >= 0; d--) {
        const double *level = tree + lay->offset[d];
        const Py_ssize_t last = lay->last[d];
        for (Py_ssize_t i = 0; i < n; i++) {
            prefetch_row(level + nodes[i] * branching, branching);
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            const double *row = level + nodes[i] * branching;
            Py_ssize_t node = nodes[i] * branching + choose_child(row, branching, &remaining[i]);
            nodes[i] = node > last ? last : node;
        }
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        Py_ssize_t leaf = nodes[i];
        if (tree[leaf] <= 0.0) {
            leaf = descend_careful(tree, lay, branching, values[i]);
        }
        out[i] = (int64_t)leaf;
    }
}

/* Recompute the inner nodes lo .. hi - 1 of level d (d >= 1) from their children. */
static void
rebuild_span(double *tree, const Layout *lay, Py_ssize_t branching, int d, Py_ssize_t lo, Py_ssize_t hi)
{
    double *level = tree + lay->offset[d];
    const double *below = tree + lay->offset[d - 1];
    for (Py_ssize_t j = lo; j < hi; j++) {
        level[j] = node_sum(below + j * branching, branching);
    }
}

/* ----------------------------------------------------------------------------------- Python functions */

PyDoc_STRVAR(find_doc,
             "find(tree, capacity, branching, values, out)\n--\n\n"
             "Prefix-sum search of every float64 value in ``values``; the leaf indices are written to the\n"
             "int64 array ``out`` (same length). ``tree`` is the flat float64 array of all levels.");

static PyObject *
py_find(PyObject *module, PyObject *args)
{
    Py_buffer tree, values, out;
    Py_ssize_t capacity, branching, n;
    Layout lay;

    (void)module;
    if (!PyArg_ParseTuple(args, "O&nnO&O&:find", float64_in, &tree, &capacity, &branching, float64_in, &values,
                          int64_out, &out)) {
        return NULL;
    }
    if (compute_layout(capacity, branching, N_ITEMS(tree), &lay) < 0) {
        goto fail;
    }
    n = N_ITEMS(values);
    if (N_ITEMS(out) != n) {
        PyErr_Format(PyExc_ValueError, "find: out has %zd entries for %zd values", N_ITEMS(out), n);
        goto fail;
    }

    Py_BEGIN_ALLOW_THREADS
    const double *t = (const double *)tree.buf;
    const double *v = (const double *)values.buf;
    int64_t *o = (int64_t *)out.buf;
    for (Py_ssize_t i = 0; i < n; i += FIND_BLOCK) {
        find_block(t, &lay, branching, v + i, o + i, n - i < FIND_BLOCK ? n - i : FIND_BLOCK);
    }
    Py_END_ALLOW_THREADS

    PyBuffer_Release(&tree);
    PyBuffer_Release(&values);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;

fail:
    PyBuffer_Release(&tree);
    PyBuffer_Release(&values);
    PyBuffer_Release(&out);
    return NULL;
}

PyDoc_STRVAR(update_doc,
             "update(tree, capacity, branching, indices, priorities)\n--\n\n"
             "Set the leaves ``indices`` (int64; duplicates allowed, the last write wins) to ``priorities``\n"
             "(float64, one per index or a single value for all) and recompute their ancestors. All indices\n"
             "are checked against [0, capacity) before anything is written.");

static PyObject *
py_update(PyObject *module, PyObject *args)
{
    Py_buffer tree, indices, priorities;
    Py_ssize_t capacity, branching, n, n_priorities, bad = -1;
    Py_ssize_t stack_scratch[STACK_SCRATCH];
    Py_ssize_t *nodes = stack_scratch;
    Layout lay;

    (void)module;
    if (!PyArg_ParseTuple(args, "O&nnO&O&:update", float64_inout, &tree, &capacity, &branching, int64_in,
                          &indices, float64_in, &priorities)) {
        return NULL;
    }
    if (compute_layout(capacity, branching, N_ITEMS(tree), &lay) < 0) {
        goto fail;
    }
    n = N_ITEMS(indices);
    n_priorities = N_ITEMS(priorities);
    if (n_priorities != n && n_priorities != 1) {
        PyErr_Format(PyExc_ValueError, "update: %zd priorities for %zd indices (expected %zd or 1)", n_priorities,
                     n, n);
        goto fail;
    }
    if (n == 0) {
        goto done;
    }
    if (n > STACK_SCRATCH) {
        nodes = PyMem_Malloc((size_t)n * sizeof(Py_ssize_t));
        if (nodes == NULL) {
            PyErr_NoMemory();
            goto fail;
        }
    }

    Py_BEGIN_ALLOW_THREADS
    double *t = (double *)tree.buf;
    const int64_t *idx = (const int64_t *)indices.buf;
    const double *p = (const double *)priorities.buf;

    /* check every index first, so a bad batch leaves the tree untouched */
    for (Py_ssize_t i = 0; i < n; i++) {
        if (idx[i] < 0 || idx[i] >= (int64_t)capacity) {
            bad = i;
            break;
        }
    }
    if (bad < 0) {
        /* leaves, in order: the last write of a duplicate index wins */
        for (Py_ssize_t i = 0; i < n; i++) {
            nodes[i] = (Py_ssize_t)idx[i];
            t[nodes[i]] = n_priorities == 1 ? p[0] : p[i];
        }
        /*
         * Then level by level, so every parent is summed from final children.  A parent shared by several
         * indices is simply recomputed again (same result); consecutive repeats are skipped.
         */
        for (int d = 1; d < lay.n_levels; d++) {
            double *level = t + lay.offset[d];
            const double *below = t + lay.offset[d - 1];
            Py_ssize_t previous = -1;
            for (Py_ssize_t i = 0; i < n; i++) {
                nodes[i] /= branching;
                prefetch_row(below + nodes[i] * branching, branching);
            }
            for (Py_ssize_t i = 0; i < n; i++) {
                Py_ssize_t node = nodes[i];
                if (node != previous) {
                    level[node] = node_sum(below + node * branching, branching);
                    previous = node;
                }
            }
        }
    }
    Py_END_ALLOW_THREADS

    if (nodes != stack_scratch) {
        PyMem_Free(nodes);
    }
    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "index %lld is out of bounds for a sum tree with capacity %zd",
                     (long long)((const int64_t *)indices.buf)[bad], capacity);
        goto fail;
    }

done:
    PyBuffer_Release(&tree);
    PyBuffer_Release(&indices);
    PyBuffer_Release(&priorities);
    Py_RETURN_NONE;

fail:
    PyBuffer_Release(&tree);
    PyBuffer_Release(&indices);
    PyBuffer_Release(&priorities);
    return NULL;
}

PyDoc_STRVAR(update_range_doc,
             "update_range(tree, capacity, branching, start, stop, priority)\n--\n\n"
             "Set the leaves start .. stop - 1 to ``priority`` and recompute the affected inner nodes.\n"
             "Nothing happens when stop <= start; otherwise 0 <= start and stop <= capacity are required.");

static PyObject *
py_update_range(PyObject *module, PyObject *args)
{
    Py_buffer tree;
    Py_ssize_t capacity, branching, start, stop;
    double priority;
    Layout lay;

    (void)module;
    if (!PyArg_ParseTuple(args, "O&nnnnd:update_range", float64_inout, &tree, &capacity, &branching, &start, &stop,
                          &priority)) {
        return NULL;
    }
    if (compute_layout(capacity, branching, N_ITEMS(tree), &lay) < 0) {
        goto fail;
    }
    if (stop <= start) {
        goto done;
    }
    if (start < 0 || stop > capacity) {
        PyErr_Format(PyExc_IndexError, "leaf range [%zd, %zd) is out of bounds for a sum tree with capacity %zd",
                     start, stop, capacity);
        goto fail;
    }

    Py_BEGIN_ALLOW_THREADS
    double *t = (double *)tree.buf;
    Py_ssize_t lo = start, hi = stop;
    for (Py_ssize_t i = lo; i < hi; i++) {
        t[i] = priority;
    }
    /* the parents of leaves lo .. hi - 1 are lo / B .. ceil(hi / B) - 1, and so on up to the root */
    for (int d = 1; d < lay.n_levels; d++) {
        lo = lo / branching;
        hi = (hi - 1) / branching + 1;
        rebuild_span(t, &lay, branching, d, lo, hi);
    }
    Py_END_ALLOW_THREADS

done:
    PyBuffer_Release(&tree);
    Py_RETURN_NONE;

fail:
    PyBuffer_Release(&tree);
    return NULL;
}

/* ------------------------------------------------------------------------------------- n-step windows */

PyDoc_STRVAR(nstep_windows_doc,
             "nstep_windows(episode_end, terminated, rewards, final_row, slots, envs, buffer_size, n_envs, pos,\n"
             "              n_step, gamma, discount_powers, targets, column, lengths, rows, final_rows)\n--\n\n"
             "Targets and observation rows of the transitions (slots[i], envs[i]) of a ring store of shape\n"
             "(buffer_size, n_envs), all store arrays flat and C-ordered: episode_end, terminated (bool),\n"
             "rewards (float32), final_row (int64). The window from slot t holds up to n_step rewards and stops\n"
             "after the first episode end and before the write head ``pos``. Written, for batch item i:\n"
             "targets (float32, 4 rows of equal length, columns column + i): r_t; gamma or 0 after a\n"
             "termination; the discounted window return (discount_powers[k] = gamma ** k, n_step + 1 of\n"
             "them); discount_powers[length], or 0 when the window ends in a termination.  lengths[i]: the\n"
             "number of rewards in the window.  rows (3 * batch): flat indices slot * n_envs + env of s_t, of\n"
             "its next observation and of the bootstrap observation after the window; final_rows (3 * batch):\n"
             "the final-observation row replacing that observation where an episode ended, else -1.");

static PyObject *
py_nstep_windows(PyObject *module, PyObject *args)
{
    Py_buffer episode_end, terminated, rewards, final_row, slots, envs, powers, targets, lengths, rows, finals;
    Py_ssize_t buffer_size, n_envs, pos, n_step, column, n, stride, bad = -1;
    double gamma;
    PyObject *result = NULL;

    (void)module;
    if (!PyArg_ParseTuple(args, "O&O&O&O&O&O&nnnndO&O&nO&O&O&:nstep_windows", bool_in, &episode_end, bool_in,
                          &terminated, float32_in, &rewards, int64_in, &final_row, int64_in, &slots, int64_in, &envs,
                          &buffer_size, &n_envs, &pos, &n_step, &gamma, float64_in, &powers, float32_out, &targets,
                          &column, int64_out, &lengths, int64_out, &rows, int64_out, &finals)) {
        return NULL;
    }
    n = N_ITEMS(slots);
    stride = N_ITEMS(targets) / 4;
    if (buffer_size < 1 || n_envs < 1 || n_step < 1 || pos < 0 || pos >= buffer_size) {
        PyErr_Format(PyExc_ValueError,
                     "nstep_windows: need buffer_size, n_envs, n_step >= 1 and 0 <= pos < buffer_size, got %zd, %zd, "
                     "%zd and pos %zd",
                     buffer_size, n_envs, n_step, pos);
        goto done;
    }
    if (N_ITEMS(episode_end) != buffer_size * n_envs || N_ITEMS(terminated) != buffer_size * n_envs ||
        N_ITEMS(rewards) != buffer_size * n_envs || N_ITEMS(final_row) != buffer_size * n_envs) {
        PyErr_Format(PyExc_ValueError, "nstep_windows: every store array must have buffer_size * n_envs = %zd items",
                     buffer_size * n_envs);
        goto done;
    }
    if (N_ITEMS(envs) != n || N_ITEMS(lengths) != n || N_ITEMS(rows) != 3 * n || N_ITEMS(finals) != 3 * n ||
        N_ITEMS(powers) != n_step + 1 || N_ITEMS(targets) != 4 * stride || column < 0 || column + n > stride) {
        PyErr_Format(PyExc_ValueError,
                     "nstep_windows: %zd slots need as many envs and lengths, 3 * %zd rows and final_rows, n_step + 1 "
                     "discount powers and targets columns %zd .. %zd of 4 equal rows",
                     n, n, column, column + n - 1);
        goto done;
    }

    Py_BEGIN_ALLOW_THREADS
    const char *ends = (const char *)episode_end.buf;
    const char *term = (const char *)terminated.buf;
    const float *rew = (const float *)rewards.buf;
    const int64_t *final = (const int64_t *)final_row.buf;
    const int64_t *slot_of = (const int64_t *)slots.buf;
    const int64_t *env_of = (const int64_t *)envs.buf;
    const double *pw = (const double *)powers.buf;
    float *out = (float *)targets.buf + column;
    int64_t *len_out = (int64_t *)lengths.buf;
    int64_t *row_out = (int64_t *)rows.buf;
    int64_t *final_out = (int64_t *)finals.buf;

    /* check every item first, so a bad batch writes nothing */
    for (Py_ssize_t i = 0; i < n; i++) {
        if (slot_of[i] < 0 || slot_of[i] >= (int64_t)buffer_size || env_of[i] < 0 || env_of[i] >= (int64_t)n_envs) {
            bad = i;
            break;
        }
    }
    if (bad < 0) {
        for (Py_ssize_t i = 0; i < n; i++) {
            const Py_ssize_t slot = (Py_ssize_t)slot_of[i], env = (Py_ssize_t)env_of[i];
            const Py_ssize_t first = slot * n_envs + env;
            /* transitions from t up to (not including) the write head */
            const Py_ssize_t available = ((pos - slot) % buffer_size + buffer_size) % buffer_size;
            double window_return = 0.0;
            Py_ssize_t k = 0, at = slot;
            while (k < n_step && k < available) {
                const Py_ssize_t flat = at * n_envs + env;
                window_return += pw[k] * (double)rew[flat];
                k++;
                if (ends[flat]) {
                    break;
                }
                at = at + 1 == buffer_size ? 0 : at + 1;
            }
            /* the window's last transition (slot - 1 for an empty window at the write head) */
            const Py_ssize_t last = ((slot + k - 1) % buffer_size + buffer_size) % buffer_size;
            const Py_ssize_t last_flat = last * n_envs + env;
            const Py_ssize_t next_slot = slot + 1 == buffer_size ? 0 : slot + 1;
            const Py_ssize_t after_last = last + 1 == buffer_size ? 0 : last + 1;

            out[i] = rew[first];
            out[stride + i] = term[first] ? 0.0f : (float)gamma;
            out[2 * stride + i] = (float)window_return;
            out[3 * stride + i] = term[last_flat] ? 0.0f : (float)pw[k];
            len_out[i] = (int64_t)k;
            row_out[i] = (int64_t)first;
            row_out[n + i] = (int64_t)(next_slot * n_envs + env);
            row_out[2 * n + i] = (int64_t)(after_last * n_envs + env);
            final_out[i] = -1;
            final_out[n + i] = ends[first] ? final[first] : -1;
            final_out[2 * n + i] = ends[last_flat] ? final[last_flat] : -1;
        }
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "transition (slot %lld, env %lld) is outside a store of %zd slots and %zd envs",
                     (long long)((const int64_t *)slots.buf)[bad], (long long)((const int64_t *)envs.buf)[bad],
                     buffer_size, n_envs);
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;

done:
    PyBuffer_Release(&episode_end);
    PyBuffer_Release(&terminated);
    PyBuffer_Release(&rewards);
    PyBuffer_Release(&final_row);
    PyBuffer_Release(&slots);
    PyBuffer_Release(&envs);
    PyBuffer_Release(&powers);
    PyBuffer_Release(&targets);
    PyBuffer_Release(&lengths);
    PyBuffer_Release(&rows);
    PyBuffer_Release(&finals);
    return result;
}

/* ------------------------------------------------------------------------------------------- module */

static PyMethodDef methods[] = {
    {"find", py_find, METH_VARARGS, find_doc},
    {"update", py_update, METH_VARARGS, update_doc},
    {"update_range", py_update_range, METH_VARARGS, update_range_doc},
    {"nstep_windows", py_nstep_windows, METH_VARARGS, nstep_windows_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT,
    "sb3_forger.forger._kernels",
    "Compiled kernels of sb3_forger.forger: the sum tree and the n-step window reader.",
    0,
    methods,
    NULL,
    NULL,
    NULL,
    NULL,
};

PyMODINIT_FUNC
PyInit__kernels(void)
{
    return PyModule_Create(&module_def);
}
