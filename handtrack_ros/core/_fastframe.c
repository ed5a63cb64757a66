/*
 * Compiled per-frame kernels of the streaming pipeline (optional: the pure-Python code in
 * pipeline.py and fusion.py is the reference and the fallback; handtrack_ros.core.compiled
 * selects which one runs).
 *
 * FrameKernel.solve: pipeline._FrameSolver.solve for one frame, the same bilinear forms
 * with the same constant matrices (given once, at construction), written as loops:
 *   Eq. (19) relative orientations (alignment folded into the tensor T), Eqs. (20)-(22)
 *   Euler angles, Section 2.4.3 clamping and the qz * qx * qy rebuild, Eqs. (23)-(26) the
 *   chain, Eq. (27) poses, fingertips and angles.
 * FrameKernel.solve_batch: SolverStage._solve's batch form (the written-out per-component
 *   steps numpy runs for many samples, not the bilinear forms above), frame by frame, for
 *   SolverStage.batch; within rounding of numpy's batch steps.
 * feed: SegmentFusion's per-frame loop over the filters (update, then both getters),
 *   copying the getters' quaternions into two (17, 4) outputs.
 * FusionKernel.sample: SegmentFusion.update's clean sample whole (copy into the fixed
 *   buffer, the gates' fast thresholds, tracking bookkeeping, the present segments'
 *   filters, NaN rows for the absent ones), so an absent segment costs nothing.
 * rotate_heading: pipeline.rotate_heading, qz(h) * q from cos, sin of h / 2 (the same
 *   operations, so the same bits as numpy's; built without FP contraction).
 * heading_mounted: FusionStage._heading_mounted's per-segment bilinear form of
 *   (cos, sin)(h / 2) and q6 (M3's qz(h) * q6 * c).
 * chain_measure: chain_corrector.ChainCorrector._measure_numpy, one block of a window
 *   of the heading corrector (M3's, on the hand's chain, and any chain's; per constraint
 *   and joint: information, gradient, residual sum and count; the excursion) as loops
 *   over samples and joints, the numpy forms' operations in their order (sums of rounding
 *   differences: ~1e-16).
 * chain_sample: chain_corrector.ChainCorrector's per-sample step (the ring of delayed
 *   rates, the sample's correction, its row of the window's buffer, the moving times),
 *   element by element (the same bits as numpy's).
 * chain_offsets: chain_corrector.ChainCorrector._offset_sums_numpy's sums (the offset
 *   states' slopes of the 2d constraint and the constraint 'off', once per window), as
 *   loops over samples and joints (within rounding of numpy's).
 *
 * Only the C compiler and the Python headers are needed: arrays come through the buffer
 * protocol (C-contiguous, float64 'd', bool '?'), their sizes are checked.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NSEG 17
#define NJ 16

typedef struct {
    PyObject_HEAD
    int parent[NJ];         /* segment of each slot's parent / child */
    int child[NJ];
    double lo[NJ * 3];      /* clamping bounds, columns (z, y, x) */
    double hi[NJ * 3];
    double length[NJ];
    double base[5 * 3];
    int dof[23];            /* flat index into eul (16, 3) per DoF */
    int pose_rows[NSEG];    /* segment <- row of (forearm pose, 16 slot poses) */
    double forearm_pose[8];
    double euler_cols[16 * 5];
    double zxy[8 * 4];
    double tq[16 * 4];
    double pos_forms[16 * 12];
    double td[12 * 4];
    char has_axis[NJ][3];   /* eul column (z, y, x) of the slot is a DoF (from dof) */
} FrameKernel;

/* ---------------------------------------------------------------- buffers */

static int
get_buf(PyObject *obj, Py_buffer *view, Py_ssize_t n, char fmt, int writable,
        const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous%s buffer is needed", name,
                     writable ? " writable" : "");
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (f[0] == '<' || f[0] == '=' || f[0] == '@')
        f++;
    Py_ssize_t isz = fmt == 'd' ? (Py_ssize_t)sizeof(double) : 1;
    if (f[0] != fmt || f[1] != '\0' || view->itemsize != isz || view->len != n * isz) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items of format '%c' expected", name, n, fmt);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* a constant table given as bytes-like float64 (n values) */
static int
copy_doubles(PyObject *obj, double *dst, Py_ssize_t n, const char *name)
{
    Py_buffer v;
    if (get_buf(obj, &v, n, 'd', 0, name) < 0)
        return -1;
    memcpy(dst, v.buf, (size_t)n * sizeof(double));
    PyBuffer_Release(&v);
    return 0;
}

static int
copy_index(PyObject *obj, int *dst, Py_ssize_t n, long bound, const char *name)
{
    double tmp[64];
    if (n > 64 || copy_doubles(obj, tmp, n, name) < 0)
        return -1;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (!(tmp[i] >= 0 && tmp[i] < bound) || tmp[i] != floor(tmp[i])) {
            PyErr_Format(PyExc_ValueError, "%s: index out of range", name);
            return -1;
        }
        dst[i] = (int)tmp[i];
    }
    return 0;
}

/* ---------------------------------------------------------------- FrameKernel */

static int
FrameKernel_init(FrameKernel *self, PyObject *args, PyObject *kwds)
{
    static char *kw[] = {"parent", "child", "lo", "hi", "length", "base", "dof",
                         "pose_rows", "forearm_pose", "euler_cols", "zxy", "tq",
                         "pos_forms", "td", NULL};
    PyObject *o[14];
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOOOOOOOO", kw, &o[0], &o[1], &o[2],
                                     &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9],
                                     &o[10], &o[11], &o[12], &o[13]))
        return -1;
    if (copy_index(o[0], self->parent, NJ, NSEG, "parent") < 0
            || copy_index(o[1], self->child, NJ, NSEG, "child") < 0
            || copy_doubles(o[2], self->lo, NJ * 3, "lo") < 0
            || copy_doubles(o[3], self->hi, NJ * 3, "hi") < 0
            || copy_doubles(o[4], self->length, NJ, "length") < 0
            || copy_doubles(o[5], self->base, 15, "base") < 0
            || copy_index(o[6], self->dof, 23, NJ * 3, "dof") < 0
            || copy_index(o[7], self->pose_rows, NSEG, NSEG, "pose_rows") < 0
            || copy_doubles(o[8], self->forearm_pose, 8, "forearm_pose") < 0
            || copy_doubles(o[9], self->euler_cols, 16 * 5, "euler_cols") < 0
            || copy_doubles(o[10], self->zxy, 8 * 4, "zxy") < 0
            || copy_doubles(o[11], self->tq, 16 * 4, "tq") < 0
            || copy_doubles(o[12], self->pos_forms, 16 * 12, "pos_forms") < 0
            || copy_doubles(o[13], self->td, 12 * 4, "td") < 0)
        return -1;
    memset(self->has_axis, 0, sizeof self->has_axis);
    for (int d = 0; d < 23; d++)
        self->has_axis[self->dof[d] / 3][self->dof[d] % 3] = 1;
    for (int j = 0; j < NJ; j++) {
        if (!self->has_axis[j][0]) {
            PyErr_SetString(PyExc_ValueError, "dof: every joint needs flexion (z) as a DoF");
            return -1;
        }
    }
    return 0;
}

/* out (m) = outer(a (na), b (nb)).ravel() @ form (na nb, m) */
static inline void
bilinear(const double *a, int na, const double *b, int nb, const double *form, int m,
         double *out)
{
    for (int k = 0; k < m; k++)
        out[k] = 0.0;
    for (int i = 0; i < na; i++) {
        for (int j = 0; j < nb; j++) {
            const double ab = a[i] * b[j];
            const double *row = form + (i * nb + j) * m;
            for (int k = 0; k < m; k++)
                out[k] += ab * row[k];
        }
    }
}

/* np.minimum(np.maximum(x, lo), hi): NaN stays NaN */
static inline double
clip(double x, double lo, double hi)
{
    if (x < lo)
        x = lo;
    if (x > hi)
        x = hi;
    return x;
}

static void
solve_frame(const FrameKernel *k, const double *q, const double *t, int constrain,
            double *tips, char *valid, double *angles, double *poses, int *no_forearm)
{
    double rel[NJ][4], eul[NJ][3], o[NJ][4], p[NJ][3], f[12];
    /* Eq. (19): rel_j = outer(q_parent, q_child).ravel() @ T_j */
    for (int j = 0; j < NJ; j++)
        bilinear(q + 4 * k->parent[j], 4, q + 4 * k->child[j], 4, t + j * 64, 4, rel[j]);
    *no_forearm = rel[0][0] != rel[0][0];
    if (*no_forearm) {          /* no forearm (or no hand) frame: the wrist is the identity */
        rel[0][0] = 1.0;
        rel[0][1] = rel[0][2] = rel[0][3] = 0.0;
    }
    /* Eqs. (20)-(22): columns num_z, num_y, den_z, den_y, sin_x of the quadratic forms */
    for (int j = 0; j < NJ; j++) {
        bilinear(rel[j], 4, rel[j], 4, k->euler_cols, 5, f);
        eul[j][0] = atan2(f[0], f[2]);
        eul[j][1] = atan2(f[1], f[3]);
        eul[j][2] = asin(clip(f[4], -1.0, 1.0));
    }
    if (constrain) {            /* Section 2.4.3: clamp, rebuild qz * qx * qy */
        for (int j = 0; j < NJ; j++) {
            double cs[3][2], zx[4], zxy[8];
            for (int a = 0; a < 3; a++) {
                eul[j][a] = clip(eul[j][a], k->lo[3 * j + a], k->hi[3 * j + a]);
                const double h = eul[j][a] * 0.5;
                cs[a][0] = cos(h);
                cs[a][1] = sin(h);
            }
            /* index 4 iz + 2 ix + iy; columns of eul: (z, y, x) */
            for (int iz = 0; iz < 2; iz++)
                for (int ix = 0; ix < 2; ix++)
                    zx[2 * iz + ix] = cs[0][iz] * cs[2][ix];
            for (int i = 0; i < 4; i++)
                for (int iy = 0; iy < 2; iy++)
                    zxy[2 * i + iy] = zx[i] * cs[1][iy];
            for (int c = 0; c < 4; c++) {
                double s = 0.0;
                for (int i = 0; i < 8; i++)
                    s += zxy[i] * k->zxy[4 * i + c];
                rel[j][c] = s;
            }
        }
    }
    /* Eqs. (23)-(26): O_child = O_parent * rel, level by level (wrist, 3 levels of 5) */
    memcpy(o[0], rel[0], sizeof o[0]);
    for (int j = 1; j < 6; j++)
        bilinear(rel[0], 4, rel[j], 4, k->tq, 4, o[j]);
    for (int j = 6; j < NJ; j++)
        bilinear(o[j - 5], 4, rel[j], 4, k->tq, 4, o[j]);
    double r0[9] = {0};
    for (int j = 0; j < NJ; j++) {
        bilinear(o[j], 4, o[j], 4, k->pos_forms, 12, f);
        for (int a = 0; a < 3; a++)
            p[j][a] = f[a] * k->length[j];
        if (j == 0)
            memcpy(r0, f + 3, sizeof r0);
    }
    /* p[1:6] += base @ R(o_wrist)^T, then each level adds its parent's origin */
    for (int i = 0; i < 5; i++) {
        for (int a = 0; a < 3; a++) {
            double s = 0.0;
            for (int c = 0; c < 3; c++)
                s += k->base[3 * i + c] * r0[3 * a + c];
            p[1 + i][a] += s;
        }
    }
    for (int i = 1; i < 6; i++)
        for (int a = 0; a < 3; a++)
            p[i][a] += p[0][a];
    for (int i = 6; i < NJ; i++)
        for (int a = 0; a < 3; a++)
            p[i][a] += p[i - 5][a];
    /* Eq. (27): poses (o, 0.5 (0, p) * o), fingertips, angles */
    double ps[NSEG][8];
    memcpy(ps[0], k->forearm_pose, sizeof ps[0]);
    for (int j = 0; j < NJ; j++) {
        memcpy(ps[1 + j], o[j], 4 * sizeof(double));
        bilinear(p[j], 3, o[j], 4, k->td, 4, ps[1 + j] + 4);
    }
    for (int s = 0; s < NSEG; s++)
        memcpy(poses + 8 * s, ps[k->pose_rows[s]], sizeof ps[0]);
    for (int i = 0; i < 5; i++) {
        int ok = 1;
        for (int a = 0; a < 3; a++) {
            const double v = p[11 + i][a];
            tips[3 * i + a] = v;
            ok &= isfinite(v) ? 1 : 0;
        }
        valid[i] = (char)ok;
    }
    const double *e = &eul[0][0];
    for (int d = 0; d < 23; d++)
        angles[d] = e[k->dof[d]];
    if (*no_forearm)
        angles[0] = angles[1] = NAN;
}

static PyObject *
FrameKernel_solve(FrameKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError,
                        "solve(q, t, constrain, tips, valid, angles, poses)");
        return NULL;
    }
    int constrain = PyObject_IsTrue(args[2]);
    if (constrain < 0)
        return NULL;
    Py_buffer b[6];
    int got = 0;
    static const Py_ssize_t size[6] = {NSEG * 4, NJ * 16 * 4, 15, 5, 23, NSEG * 8};
    static const char fmt[6] = {'d', 'd', 'd', '?', 'd', 'd'};
    static const char *name[6] = {"q", "t", "tips", "valid", "angles", "poses"};
    for (; got < 6; got++) {
        PyObject *obj = args[got < 2 ? got : got + 1];
        if (get_buf(obj, &b[got], size[got], fmt[got], got >= 2, name[got]) < 0)
            break;
    }
    if (got < 6) {
        for (int i = 0; i < got; i++)
            PyBuffer_Release(&b[i]);
        return NULL;
    }
    int nf;
    solve_frame(self, b[0].buf, b[1].buf, constrain, b[2].buf, b[3].buf, b[4].buf,
                b[5].buf, &nf);
    for (int i = 0; i < 6; i++)
        PyBuffer_Release(&b[i]);
    return PyBool_FromLong(nf);
}

/* ---------------------------------------------------------------- batch frames
 * SolverStage._solve's batch form (pipeline.py, n > _SMALL_N: the written-out
 * per-component products) for one frame, the same operations in the same order, so that
 * compiled and numpy batches agree to rounding (the matrix products that numpy hands to
 * BLAS, R(O_hand) and the WCS, are sums here in index order) and NaN rows stay NaN the
 * same way. ``al``: NULL (no alignment) or cos (17), sin (17) of the half heading
 * corrections and the WCS matrix (4, 4) with q * c = W q. */
static inline void
qmul4(const double *a, const double *b, double *o)
{
    o[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    o[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    o[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    o[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}

static void
solve_batch_frame(const FrameKernel *k, const double *q, const double *al, int constrain,
                  int hinge, double *tips, char *valid, double *angles, double *poses)
{
    double qa[NSEG][4], rel[NJ][4], eul[NJ][3], o[NJ][4], p[NJ][3];
    const double *qs[NSEG];
    if (al != NULL) {       /* heading alignment, Section 2.4.2: qz(delta) * q */
        for (int s = 0; s < NSEG; s++) {
            const double c = al[s], sn = al[NSEG + s], *v = q + 4 * s;
            qa[s][0] = c * v[0] - sn * v[3];
            qa[s][1] = c * v[1] - sn * v[2];
            qa[s][2] = c * v[2] + sn * v[1];
            qa[s][3] = c * v[3] + sn * v[0];
            qs[s] = qa[s];
        }
    } else {
        for (int s = 0; s < NSEG; s++)
            qs[s] = q + 4 * s;
    }
    /* Eq. (19): rel_j = conj(q_parent) * q_child; the wrist's parent is the WCS */
    for (int j = 0; j < NJ; j++) {
        double a[4];
        const double *qp = qs[k->parent[j]];
        if (j == 0 && al != NULL) {
            const double *w = al + 2 * NSEG;
            for (int i = 0; i < 4; i++)
                a[i] = w[4 * i] * qp[0] + w[4 * i + 1] * qp[1] + w[4 * i + 2] * qp[2]
                    + w[4 * i + 3] * qp[3];
        } else {
            memcpy(a, qp, sizeof a);
        }
        a[1] = a[1] * -1.0;
        a[2] = a[2] * -1.0;
        a[3] = a[3] * -1.0;
        qmul4(a, qs[k->child[j]], rel[j]);
    }
    const int no_forearm = !isfinite(rel[0][0]);
    if (no_forearm) {           /* no forearm (or no hand) frame: the wrist is the identity */
        rel[0][0] = 1.0;
        rel[0][1] = rel[0][2] = rel[0][3] = 0.0;
    }
    /* Eqs. (20)-(22) where they are a DoF; columns of eul: (z, y, x) */
    for (int j = 0; j < NJ; j++) {
        const double r0 = rel[j][0], r1 = rel[j][1], r2 = rel[j][2], r3 = rel[j][3];
        eul[j][0] = atan2(2.0 * (r0 * r3 - r1 * r2), r0 * r0 - r1 * r1 + r2 * r2 - r3 * r3);
        eul[j][1] = k->has_axis[j][1]
            ? atan2(2.0 * (r0 * r2 - r1 * r3), r0 * r0 - r1 * r1 - r2 * r2 + r3 * r3) : 0.0;
        eul[j][2] = k->has_axis[j][2]
            ? asin(clip(2.0 * (r0 * r1 + r2 * r3), -1.0, 1.0)) : 0.0;
    }
    if (constrain) {            /* Section 2.4.3: clamp, rebuild qz * qx * qy */
        for (int j = 0; j < NJ; j++) {
            double cs[3][2] = {{1.0, 0.0}, {1.0, 0.0}, {1.0, 0.0}};
            for (int a = 0; a < 3; a++) {
                if (!k->has_axis[j][a])
                    continue;
                eul[j][a] = clip(eul[j][a], k->lo[3 * j + a], k->hi[3 * j + a]);
                const double h = 0.5 * eul[j][a];
                cs[a][0] = cos(h);
                cs[a][1] = sin(h);
            }
            double *r = rel[j];
            r[0] = cs[0][0];
            r[1] = 0.0;
            r[2] = 0.0;
            r[3] = cs[0][1];
            if (k->has_axis[j][2]) {        /* qz * qx = (cz cx, cz sx, sz sx, sz cx) */
                r[0] = cs[0][0] * cs[2][0];
                r[1] = cs[0][0] * cs[2][1];
                r[2] = cs[0][1] * cs[2][1];
                r[3] = cs[0][1] * cs[2][0];
            }
            if (k->has_axis[j][1]) {        /* * qy = (cy, 0, sy, 0) */
                const double c = cs[1][0], s = cs[1][1];
                const double a0 = r[0], a1 = r[1], a2 = r[2], a3 = r[3];
                r[0] = a0 * c - a2 * s;
                r[1] = a1 * c - a3 * s;
                r[2] = a0 * s + a2 * c;
                r[3] = a1 * s + a3 * c;
            }
        }
    }
    /* Eqs. (23)-(26): O_child = O_parent * rel, level by level (wrist, 3 levels of 5) */
    memcpy(o[0], rel[0], sizeof o[0]);
    for (int j = 1; j < 6; j++)
        qmul4(o[0], rel[j], o[j]);
    for (int j = 6; j < NJ; j++) {
        const double *a = o[j - 5];
        if (hinge) {            /* a * (c, 0, 0, s), c and s from rel's w and z */
            const double c = rel[j][0], s = rel[j][3];
            o[j][0] = a[0] * c - a[3] * s;
            o[j][1] = a[1] * c + a[2] * s;
            o[j][2] = a[2] * c - a[1] * s;
            o[j][3] = a[0] * s + a[3] * c;
        } else {
            qmul4(a, rel[j], o[j]);
        }
    }
    /* R(O) (0, l, 0): the y column of each rotation matrix times the bone length */
    for (int j = 0; j < NJ; j++) {
        const double ow = o[j][0], ox = o[j][1], oy = o[j][2], oz = o[j][3];
        p[j][0] = (2.0 * (ox * oy) - 2.0 * (ow * oz)) * k->length[j];
        p[j][1] = (ow * ow - ox * ox + oy * oy - oz * oz) * k->length[j];
        p[j][2] = (2.0 * (oy * oz) + 2.0 * (ow * ox)) * k->length[j];
    }
    {   /* the level-1 joint centres: R(O_hand) base, then each level adds its parent's */
        const double w = o[0][0], x = o[0][1], y = o[0][2], z = o[0][3];
        const double ww = w * w, xx = x * x, yy = y * y, zz = z * z;
        const double R[3][3] = {
            {ww + xx - yy - zz, 2.0 * (x * y) - 2.0 * (w * z), 2.0 * (x * z) + 2.0 * (w * y)},
            {2.0 * (x * y) + 2.0 * (w * z), ww - xx + yy - zz, 2.0 * (y * z) - 2.0 * (w * x)},
            {2.0 * (x * z) - 2.0 * (w * y), 2.0 * (y * z) + 2.0 * (w * x), ww - xx - yy + zz}};
        for (int f = 0; f < 5; f++) {
            const double *b = k->base + 3 * f;
            for (int a = 0; a < 3; a++)
                p[1 + f][a] += b[0] * R[a][0] + b[1] * R[a][1] + b[2] * R[a][2];
        }
    }
    for (int i = 1; i < 6; i++)
        for (int a = 0; a < 3; a++)
            p[i][a] += p[0][a];
    for (int i = 6; i < NJ; i++)
        for (int a = 0; a < 3; a++)
            p[i][a] += p[i - 5][a];
    /* Eq. (27): poses (o, 0.5 (0, p) * o), fingertips, angles */
    for (int s = 0; s < NSEG; s++) {
        double *d = poses + 8 * s;
        const int r = k->pose_rows[s];
        if (r == 0) {
            memcpy(d, k->forearm_pose, 8 * sizeof(double));
            continue;
        }
        const int j = r - 1;
        const double h[4] = {0.0, p[j][0] * 0.5, p[j][1] * 0.5, p[j][2] * 0.5};
        memcpy(d, o[j], 4 * sizeof(double));
        qmul4(h, o[j], d + 4);
    }
    for (int i = 0; i < 5; i++) {
        int ok = 1;
        for (int a = 0; a < 3; a++) {
            const double v = p[11 + i][a];
            tips[3 * i + a] = v;
            ok &= isfinite(v) ? 1 : 0;
        }
        valid[i] = (char)ok;
    }
    const double *e = &eul[0][0];
    for (int d = 0; d < 23; d++)
        angles[d] = e[k->dof[d]];
    if (no_forearm)
        angles[0] = angles[1] = NAN;
}

static PyObject *
FrameKernel_solve_batch(FrameKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError,
                        "solve_batch(q, al, constrain, hinge, tips, valid, angles, poses, n)");
        return NULL;
    }
    int constrain = PyObject_IsTrue(args[2]);
    int hinge = PyObject_IsTrue(args[3]);
    Py_ssize_t n = PyLong_AsSsize_t(args[8]);
    if (constrain < 0 || hinge < 0 || (n == -1 && PyErr_Occurred()))
        return NULL;
    if (n < 0) {
        PyErr_SetString(PyExc_ValueError, "solve_batch: n must not be negative");
        return NULL;
    }
    if (hinge && !constrain) {
        PyErr_SetString(PyExc_ValueError, "solve_batch: hinge needs constrain");
        return NULL;
    }
    const int has_al = args[1] != Py_None;
    Py_buffer b[6];
    int got = 0;
    const Py_ssize_t size[6] = {n * NSEG * 4, 2 * NSEG + 16, n * 15, n * 5, n * 23,
                                n * NSEG * 8};
    static const char fmt[6] = {'d', 'd', 'd', '?', 'd', 'd'};
    static const char *name[6] = {"q", "al", "tips", "valid", "angles", "poses"};
    static const int arg[6] = {0, 1, 4, 5, 6, 7};
    for (; got < 6; got++) {
        if (got == 1 && !has_al) {
            b[1].obj = NULL;
            continue;
        }
        if (get_buf(args[arg[got]], &b[got], size[got], fmt[got], got >= 2, name[got]) < 0)
            break;
    }
    if (got < 6) {
        for (int i = 0; i < got; i++)
            if (i != 1 || has_al)
                PyBuffer_Release(&b[i]);
        return NULL;
    }
    const double *q = b[0].buf, *al = has_al ? b[1].buf : NULL;
    double *tips = b[2].buf, *angles = b[4].buf, *poses = b[5].buf;
    char *valid = b[3].buf;
    for (Py_ssize_t i = 0; i < n; i++)
        solve_batch_frame(self, q + i * NSEG * 4, al, constrain, hinge, tips + i * 15,
                          valid + i * 5, angles + i * 23, poses + i * NSEG * 8);
    for (int i = 0; i < 6; i++)
        if (i != 1 || has_al)
            PyBuffer_Release(&b[i]);
    Py_RETURN_NONE;
}

static PyMethodDef FrameKernel_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))FrameKernel_solve, METH_FASTCALL,
     "solve(q (17, 4), t (16, 16, 4), constrain, tips (5, 3), valid (5,) bool, "
     "angles (23,), poses (17, 8)) -> no_forearm: one frame of _FrameSolver.solve into "
     "the given outputs."},
    {"solve_batch", (PyCFunction)(void (*)(void))FrameKernel_solve_batch, METH_FASTCALL,
     "solve_batch(q (n, 17, 4), al (cos (17), sin (17), wcs (4, 4)) or None, constrain, "
     "hinge, tips (n, 5, 3), valid (n, 5) bool, angles (n, 23), poses (n, 17, 8), n): "
     "SolverStage._solve's batch form, frame by frame, into the given outputs."},
    {NULL, NULL, 0, NULL}
};

static PyTypeObject FrameKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "handtrack_ros.core._fastframe.FrameKernel",
    .tp_basicsize = sizeof(FrameKernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The frame solver's constant tables; solve() runs one frame.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)FrameKernel_init,
    .tp_methods = FrameKernel_methods,
};

/* ---------------------------------------------------------------- feed */

/* copy a getter's result (4 float64) into dst */
static int
take_quat(PyObject *r, double *dst)
{
    Py_buffer v;
    if (get_buf(r, &v, 4, 'd', 0, "filter output") < 0)
        return -1;
    memcpy(dst, v.buf, 4 * sizeof(double));
    PyBuffer_Release(&v);
    return 0;
}

static PyObject *
fast_feed(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "feed(feeds, get6, get9, q6, q9)");
        return NULL;
    }
    PyObject *feeds = args[0], *get6 = args[1], *get9 = args[2];
    if (!PyList_Check(feeds) || !PyList_Check(get6) || !PyList_Check(get9)) {
        PyErr_SetString(PyExc_TypeError, "feed: feeds, get6 and get9 must be lists");
        return NULL;
    }
    Py_ssize_t n = PyList_GET_SIZE(feeds);
    if (PyList_GET_SIZE(get6) != n || PyList_GET_SIZE(get9) != n || n > 4096) {
        PyErr_SetString(PyExc_ValueError, "feed: lists of different lengths");
        return NULL;
    }
    Py_buffer o6, o9;
    if (get_buf(args[3], &o6, n * 4, 'd', 1, "q6") < 0)
        return NULL;
    if (get_buf(args[4], &o9, n * 4, 'd', 1, "q9") < 0) {
        PyBuffer_Release(&o6);
        return NULL;
    }
    PyObject *ret = NULL;
    for (Py_ssize_t s = 0; s < n; s++) {       /* (update, gyr, acc, mag) per filter */
        PyObject *item = PyList_GET_ITEM(feeds, s);
        if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 4) {
            PyErr_SetString(PyExc_TypeError, "feed: items (update, gyr, acc, mag)");
            goto done;
        }
        Py_INCREF(item);                /* held while its update runs */
        PyObject *r = PyObject_Vectorcall(PyTuple_GET_ITEM(item, 0),
                                          &PyTuple_GET_ITEM(item, 1), 3, NULL);
        Py_DECREF(item);
        if (r == NULL)
            goto done;
        Py_DECREF(r);
    }
    for (int which = 0; which < 2; which++) {  /* all 6D getters, then all 9D ones */
        PyObject *lst = which ? get9 : get6;
        double *dst = which ? o9.buf : o6.buf;
        for (Py_ssize_t s = 0; s < n; s++) {
            PyObject *get = PyList_GET_ITEM(lst, s);
            Py_INCREF(get);
            PyObject *r = PyObject_CallNoArgs(get);
            Py_DECREF(get);
            if (r == NULL)
                goto done;
            int bad = take_quat(r, dst + 4 * s);
            Py_DECREF(r);
            if (bad)
                goto done;
        }
    }
    ret = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&o6);
    PyBuffer_Release(&o9);
    return ret;
}

/* ---------------------------------------------------------------- FusionKernel */

/* SegmentFusion.update's clean sample (see fusion.py): the inputs copied into the fixed
 * buffer, the gates' fast thresholds checked (|v| < fast, NaN fails) for the present
 * segments, and, when every present segment passes and no tracked segment (one with a
 * last good rate) is missing, the present segments' filters fed (update, then both
 * getters) and the others' output rows NaN. The fixed arrays (buffer, thresholds,
 * tracking state) and the filters' bound methods are taken once, at construction. */
typedef struct {
    PyObject_HEAD
    Py_buffer buf;          /* (3, 17, 3) float64: gyr, acc, mag as fed */
    Py_buffer fast;         /* (3, 17) float64: fast thresholds per sensor and segment */
    Py_buffer has_last;     /* (17,) bool: tracked (a last good rate is known) */
    Py_buffer last;         /* (17, 3) float64: last good rate */
    int nbuf;               /* buffers held (in the order above) */
    PyObject *feeds[NSEG];  /* (update, gyr row, acc row, mag row) per segment */
    PyObject *get6[NSEG];
    PyObject *get9[NSEG];
} FusionKernel;

static void
FusionKernel_clear(FusionKernel *self)
{
    Py_buffer *b[4] = {&self->buf, &self->fast, &self->has_last, &self->last};
    for (int i = 0; i < self->nbuf; i++)
        PyBuffer_Release(b[i]);
    self->nbuf = 0;
    for (int s = 0; s < NSEG; s++) {
        Py_CLEAR(self->feeds[s]);
        Py_CLEAR(self->get6[s]);
        Py_CLEAR(self->get9[s]);
    }
}

static void
FusionKernel_dealloc(FusionKernel *self)
{
    FusionKernel_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int
FusionKernel_init(FusionKernel *self, PyObject *args, PyObject *kwds)
{
    static char *kw[] = {"buf", "fast", "has_last", "last", "feeds", "get6", "get9", NULL};
    PyObject *o[7];
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOO", kw, &o[0], &o[1], &o[2], &o[3],
                                     &o[4], &o[5], &o[6]))
        return -1;
    FusionKernel_clear(self);
    Py_buffer *b[4] = {&self->buf, &self->fast, &self->has_last, &self->last};
    static const Py_ssize_t size[4] = {3 * NSEG * 3, 3 * NSEG, NSEG, NSEG * 3};
    static const char fmt[4] = {'d', 'd', '?', 'd'};
    static const int writable[4] = {1, 0, 1, 1};
    static const char *name[4] = {"buf", "fast", "has_last", "last"};
    for (int i = 0; i < 4; i++) {
        if (get_buf(o[i], b[i], size[i], fmt[i], writable[i], name[i]) < 0) {
            FusionKernel_clear(self);
            return -1;
        }
        self->nbuf = i + 1;
    }
    for (int i = 4; i < 7; i++) {
        if (!PyList_Check(o[i]) || PyList_GET_SIZE(o[i]) != NSEG) {
            PyErr_Format(PyExc_TypeError, "FusionKernel: %s must be a list of %d items",
                         kw[i], NSEG);
            FusionKernel_clear(self);
            return -1;
        }
    }
    for (int s = 0; s < NSEG; s++) {
        PyObject *item = PyList_GET_ITEM(o[4], s);
        if (!PyTuple_Check(item) || PyTuple_GET_SIZE(item) != 4) {
            PyErr_SetString(PyExc_TypeError, "FusionKernel: feeds items (update, gyr, acc, mag)");
            FusionKernel_clear(self);
            return -1;
        }
        self->feeds[s] = Py_NewRef(item);
        self->get6[s] = Py_NewRef(PyList_GET_ITEM(o[5], s));
        self->get9[s] = Py_NewRef(PyList_GET_ITEM(o[6], s));
    }
    return 0;
}

/* an input that sample() can take (0), or not (1: the Python path takes it; no error) */
static int
input_buf(PyObject *obj, Py_buffer *view, Py_ssize_t n, char fmt)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Clear();
        return 1;
    }
    const char *f = view->format ? view->format : "B";
    if (f[0] == '<' || f[0] == '=' || f[0] == '@')
        f++;
    Py_ssize_t isz = fmt == 'd' ? (Py_ssize_t)sizeof(double) : 1;
    if (f[0] != fmt || f[1] != '\0' || view->itemsize != isz || view->len != n * isz) {
        PyBuffer_Release(view);
        return 1;
    }
    return 0;
}

/* the checks: 1 if every present segment passes and no tracked one is missing */
static int
clean_sample(const double *b, const double *fast, const char *p, const char *tracked)
{
    for (int s = 0; s < NSEG; s++) {
        if (!p[s]) {
            if (tracked[s])
                return 0;
            continue;
        }
        for (int k = 0; k < 2; k++) {
            const double *v = b + k * NSEG * 3 + 3 * s;
            double lim = fast[k * NSEG + s];
            if (!(fabs(v[0]) < lim && fabs(v[1]) < lim && fabs(v[2]) < lim))
                return 0;
        }
        const double *m = b + 2 * NSEG * 3 + 3 * s;
        double lim = fast[2 * NSEG + s];
        if (fabs(m[0]) >= lim || fabs(m[1]) >= lim || fabs(m[2]) >= lim)
            return 0;
    }
    return 1;
}

static PyObject *
FusionKernel_sample(FusionKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "sample(gyr, acc, mag, present, q6, q9)");
        return NULL;
    }
    if (self->nbuf != 4) {
        PyErr_SetString(PyExc_RuntimeError, "FusionKernel: not initialised");
        return NULL;
    }
    Py_buffer in[4];
    int got = 0;
    for (; got < 4; got++)
        if (input_buf(args[got], &in[got], got < 3 ? NSEG * 3 : NSEG, got < 3 ? 'd' : '?'))
            break;
    double *b = self->buf.buf;
    const char *p = got == 4 ? in[3].buf : NULL;
    int clean = 0;
    if (got == 4) {
        for (int k = 0; k < 3; k++)
            memcpy(b + k * NSEG * 3, in[k].buf, NSEG * 3 * sizeof(double));
        clean = clean_sample(b, self->fast.buf, p, self->has_last.buf);
    }
    char pres[NSEG];
    if (clean)
        memcpy(pres, p, NSEG);
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&in[i]);
    if (!clean)
        return PyLong_FromLong(-1);
    Py_buffer o6, o9;
    if (get_buf(args[4], &o6, NSEG * 4, 'd', 1, "q6") < 0)
        return NULL;
    if (get_buf(args[5], &o9, NSEG * 4, 'd', 1, "q9") < 0) {
        PyBuffer_Release(&o6);
        return NULL;
    }
    /* NaN rows of the magnetometer are "no sample" (a slower magnetometer): zero for VQF,
     * whole rows, as in batch */
    double *m = b + 2 * NSEG * 3;
    for (int s = 0; s < NSEG; s++)
        if (isnan(m[3 * s]) || isnan(m[3 * s + 1]) || isnan(m[3 * s + 2]))
            m[3 * s] = m[3 * s + 1] = m[3 * s + 2] = 0.0;
    char *tracked = self->has_last.buf;
    double *last = self->last.buf;
    int nfed = 0;
    for (int s = 0; s < NSEG; s++) {
        if (pres[s]) {
            memcpy(last + 3 * s, b + 3 * s, 3 * sizeof(double));
            tracked[s] = 1;
            nfed++;
        }
    }
    PyObject *ret = NULL;
    for (int s = 0; s < NSEG; s++) {
        if (!pres[s])
            continue;
        PyObject *item = self->feeds[s];
        Py_INCREF(item);
        PyObject *r = PyObject_Vectorcall(PyTuple_GET_ITEM(item, 0),
                                          &PyTuple_GET_ITEM(item, 1), 3, NULL);
        Py_DECREF(item);
        if (r == NULL)
            goto done;
        Py_DECREF(r);
    }
    for (int which = 0; which < 2; which++) {  /* all 6D getters, then all 9D ones */
        double *dst = which ? o9.buf : o6.buf;
        for (int s = 0; s < NSEG; s++) {
            if (!pres[s]) {
                dst[4 * s] = dst[4 * s + 1] = dst[4 * s + 2] = dst[4 * s + 3] = NAN;
                continue;
            }
            PyObject *get = which ? self->get9[s] : self->get6[s];
            Py_INCREF(get);
            PyObject *r = PyObject_CallNoArgs(get);
            Py_DECREF(get);
            if (r == NULL)
                goto done;
            int bad = take_quat(r, dst + 4 * s);
            Py_DECREF(r);
            if (bad)
                goto done;
        }
    }
    ret = PyLong_FromLong(nfed);
done:
    PyBuffer_Release(&o6);
    PyBuffer_Release(&o9);
    return ret;
}

static PyMethodDef FusionKernel_methods[] = {
    {"sample", (PyCFunction)(void (*)(void))FusionKernel_sample, METH_FASTCALL,
     "sample(gyr (17, 3), acc, mag, present (17,) bool, q6 (17, 4), q9 (17, 4)) -> n: "
     "one clean sample of SegmentFusion.update: the n present segments' filters fed, "
     "their quaternions into q6 and q9 (NaN rows for the others); -1 (nothing done but "
     "the copy into the buffer) when a present sample is above a fast threshold (or NaN), "
     "a tracked segment is missing, or an input is not a C-contiguous float64 (bool) "
     "array of that size: the Python path decides then."},
    {NULL, NULL, 0, NULL}
};

static PyTypeObject FusionKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "handtrack_ros.core._fastframe.FusionKernel",
    .tp_basicsize = sizeof(FusionKernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "FusionKernel(buf, fast, has_last, last, feeds, get6, get9): SegmentFusion's "
              "fixed arrays and filters; sample() runs one clean sample.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)FusionKernel_init,
    .tp_dealloc = (destructor)FusionKernel_dealloc,
    .tp_methods = FusionKernel_methods,
};

/* ---------------------------------------------------------------- M3 rotations */

static PyObject *
fast_rotate_heading(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "rotate_heading(c, s, q, out, n)");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[4]);
    if (n < 0 || n > PY_SSIZE_T_MAX / 64) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "rotate_heading: n out of range");
        return NULL;
    }
    Py_buffer b[4];
    static const char *name[4] = {"c", "s", "q", "out"};
    const Py_ssize_t size[4] = {n, n, 4 * n, 4 * n};
    int got = 0;
    for (; got < 4; got++)
        if (get_buf(args[got], &b[got], size[got], 'd', got == 3, name[got]) < 0)
            break;
    if (got == 4) {
        const double *c = b[0].buf, *sn = b[1].buf, *q = b[2].buf;
        double *out = b[3].buf;
        for (Py_ssize_t i = 0; i < n; i++) {
            const double w = q[4 * i], x = q[4 * i + 1], y = q[4 * i + 2], z = q[4 * i + 3];
            /* c q + s (q[[3, 2, 1, 0]] * (-1, -1, 1, 1)), term by term */
            out[4 * i] = c[i] * w + sn[i] * (z * -1.0);
            out[4 * i + 1] = c[i] * x + sn[i] * (y * -1.0);
            out[4 * i + 2] = c[i] * y + sn[i] * (x * 1.0);
            out[4 * i + 3] = c[i] * z + sn[i] * (w * 1.0);
        }
    }
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&b[i]);
    if (got < 4)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *
fast_heading_mounted(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "heading_mounted(cs, q, form, out)");
        return NULL;
    }
    Py_buffer b[4];
    static const char *name[4] = {"cs", "q", "form", "out"};
    static const Py_ssize_t size[4] = {NSEG * 2, NSEG * 4, NSEG * 8 * 4, NSEG * 4};
    int got = 0;
    for (; got < 4; got++)
        if (get_buf(args[got], &b[got], size[got], 'd', got == 3, name[got]) < 0)
            break;
    if (got == 4) {
        const double *cs = b[0].buf, *q = b[1].buf, *form = b[2].buf;
        double *out = b[3].buf;
        for (int s = 0; s < NSEG; s++)
            bilinear(cs + 2 * s, 2, q + 4 * s, 4, form + 32 * s, 4, out + 4 * s);
    }
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&b[i]);
    if (got < 4)
        return NULL;
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------- heading corrector */

/* the numpy forms of quaternion.py, in their order of operations */
static inline void
q_mul(const double *a, const double *b, double *o)
{
    const double aw = a[0], ax = a[1], ay = a[2], az = a[3];
    const double bw = b[0], bx = b[1], by = b[2], bz = b[3];
    o[0] = aw * bw - ax * bx - ay * by - az * bz;
    o[1] = aw * bx + ax * bw + ay * bz - az * by;
    o[2] = aw * by - ax * bz + ay * bw + az * bx;
    o[3] = aw * bz + ax * by - ay * bx + az * bw;
}

static inline void
v_cross(const double *a, const double *b, double *o)
{
    o[0] = a[1] * b[2] - a[2] * b[1];
    o[1] = a[2] * b[0] - a[0] * b[2];
    o[2] = a[0] * b[1] - a[1] * b[0];
}

/* q * (0, v) * q^*: v + w t + u x t with t = 2 u x v */
static inline void
q_rotate(const double *q, const double *v, double *o)
{
    double t[3], c[3];
    v_cross(q + 1, v, t);
    for (int i = 0; i < 3; i++)
        t[i] = 2.0 * t[i];
    v_cross(q + 1, t, c);
    for (int i = 0; i < 3; i++)
        o[i] = v[i] + q[0] * t[i] + c[i];
}

/* The largest rotation angle of q * ref^* (qangle(qmul(q, qconj(ref))), invalid: 0) seen
 * so far, kept as the (sin, cos) pair (s, c) of its half angle, up to scale: the angle
 * 2 atan2(s, |w|) grows with s / |w|, so one atan2 per window replaces one per sample. */
static inline void
max_angle(const double *q, const double *ref, double *best)
{
    double rc[4] = {ref[0], -ref[1], -ref[2], -ref[3]}, o[4];
    q_mul(q, rc, o);
    double s = sqrt(o[1] * o[1] + o[2] * o[2] + o[3] * o[3]), c = fabs(o[0]);
    if (!isfinite(s) || !isfinite(c)) {     /* as numpy: atan2 of inf, NaN is dropped */
        const double h = atan2(s, c);
        if (!isfinite(h))
            return;
        s = sin(h);
        c = cos(h);
    }
    if (s * best[1] > best[0] * c) {
        best[0] = s;
        best[1] = c;
    }
}

/* global horizontal rotation by Delta of a vector's (x, y) */
static inline void
rot_z(double c, double s, double *g)
{
    const double x = g[0], y = g[1];
    g[0] = c * x - s * y;
    g[1] = s * x + c * y;
}

/* acc + dw x r + w x (w x r) */
static inline void
centre_acc(const double *acc, const double *w, const double *dw, const double *r, double *o)
{
    double a[3], b[3], c[3];
    v_cross(dw, r, a);
    v_cross(w, r, b);
    v_cross(w, b, c);
    for (int i = 0; i < 3; i++)
        o[i] = acc[i] + a[i] + c[i];
}

/* ---------------------------------------------------------------- chain measurements */

/* w * H H^T, w * H f, w f^2 and the count of one used sample into constraint c's sums */
static inline void
chain_add(double *Y, double *y, double *r, double *cnt, int k, double w, double f,
          const double *H)
{
    for (int a = 0; a < k; a++) {
        for (int b = 0; b < k; b++)
            Y[k * a + b] += w * H[a] * H[b];
        y[a] += w * H[a] * f;
    }
    *r += w * f * f;
    *cnt += 1.0;
}

enum { CH_NB = 19 };

static PyObject *
fast_chain_measure(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != 23) {
        PyErr_SetString(PyExc_TypeError,
                        "chain_measure(qa, gyr, acc, prev, valid, tau, x, table, ax_p, ax_c, "
                        "n_imu, cos2, r_p, r_c, ref, params, Y, y, r, cnt, ex, n, shape)");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[21]);
    PyObject *shape = args[22];
    if (n < 1 || !PyTuple_Check(shape) || PyTuple_GET_SIZE(shape) != 2) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "chain_measure: n or shape (S, J) out of range");
        return NULL;
    }
    const long S = PyLong_AsLong(PyTuple_GET_ITEM(shape, 0));
    const long J = PyLong_AsLong(PyTuple_GET_ITEM(shape, 1));
    if (PyErr_Occurred())
        return NULL;
    if (S < 2 || S > 64 || J < 1 || J > 64 || n > PY_SSIZE_T_MAX / (S * 4 * 8)) {
        PyErr_SetString(PyExc_ValueError, "chain_measure: n or shape (S, J) out of range");
        return NULL;
    }
    /* params: min_rate, min_horizontal, sigma_hinge, sigma_2d, sigma_acc, min_acc,
     * rate / d, rate_state, beta_on */
    PyObject *pt = args[15];
    if (!PyTuple_Check(pt) || PyTuple_GET_SIZE(pt) != 9) {
        PyErr_SetString(PyExc_TypeError, "chain_measure: params must be a tuple of 9 floats");
        return NULL;
    }
    double par[9];
    for (int i = 0; i < 9; i++) {
        par[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(pt, i));
        if (par[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    const int k = par[8] != 0.0 ? 4 : 2;
    const int has_ref = args[14] != Py_None;
    /* buffers: inputs 0-14 (ref: 14), outputs Y, y, r, cnt, ex (15-19 -> args 16-20) */
    static const char *name[CH_NB + 1] = {"qa", "gyr", "acc", "prev", "valid", "tau", "x",
                                          "table", "ax_p", "ax_c", "n_imu", "cos2", "r_p",
                                          "r_c", "ref", "Y", "y", "r", "cnt", "ex"};
    const Py_ssize_t size[CH_NB + 1] = {n * S * 4, n * S * 3, n * S * 3, n * S * 3, n * S,
                                        n * J, J * 2, J * 5, J * 3, J * 3, S * 3, J, J * 3,
                                        J * 3, S * 4, 3 * J * k * k, 3 * J * k, 3 * J, 3 * J,
                                        J};
    Py_buffer b[CH_NB + 1];
    char got[CH_NB + 1] = {0};
    int fail = 0;
    for (int i = 0; i <= CH_NB && !fail; i++) {
        const int arg = i < 15 ? i : i + 1;
        if (i == 14 && !has_ref)
            continue;
        fail = get_buf(args[arg], &b[i], size[i], i == 4 ? '?' : 'd', i >= 15, name[i]) < 0;
        got[i] = !fail;
    }
    int pi[64], ci[64];
    char en[64][3];
    if (!fail) {
        const double *tab = b[7].buf;       /* per joint: parent, child, hinge, 2d, acc */
        for (long j = 0; j < J && !fail; j++) {
            const double *row = tab + 5 * j;
            for (int c = 0; c < 5; c++) {
                const double bound = c < 2 ? (double)S : 2.0;
                if (!(row[c] >= 0 && row[c] < bound) || row[c] != floor(row[c]))
                    fail = 1;
            }
            if (fail) {
                PyErr_SetString(PyExc_ValueError, "chain_measure: table out of range");
                break;
            }
            pi[j] = (int)row[0];
            ci[j] = (int)row[1];
            for (int c = 0; c < 3; c++)
                en[j][c] = row[2 + c] != 0.0;
        }
    }
    if (!fail) {
        const double *qa = b[0].buf, *gyr = b[1].buf, *acc = b[2].buf, *prev = b[3].buf;
        const char *valid = b[4].buf;
        const double *tau = b[5].buf, *x = b[6].buf, *ax_p = b[8].buf, *ax_c = b[9].buf;
        const double *n_imu = b[10].buf, *cos2 = b[11].buf, *r_p = b[12].buf;
        const double *r_c = b[13].buf;
        double *Y = b[15].buf, *yv = b[16].buf, *rr = b[17].buf, *cnt = b[18].buf;
        double *ex = b[19].buf;
        const double min_rate = par[0], mh = par[1], mh2 = par[1] * par[1];
        const double s_h = par[2] * par[2], w_2d = 1.0 / (par[3] * par[3]);
        const double s_a = par[4] * par[4], min_acc = par[5], rd = par[6];
        const int rate_state = par[7] != 0.0, beta_on = k == 4;
        memset(Y, 0, sizeof(double) * (size_t)(3 * J * k * k));
        memset(yv, 0, sizeof(double) * (size_t)(3 * J * k));
        memset(rr, 0, sizeof(double) * (size_t)(3 * J));
        memset(cnt, 0, sizeof(double) * (size_t)(3 * J));
        double best[64][2];
        for (long s = 0; s < S; s++) {
            best[s][0] = 0.0;
            best[s][1] = 1.0;
        }
        for (Py_ssize_t t = 0; t < n; t++) {
            const double *q_t = qa + t * S * 4, *g_t = gyr + t * S * 3;
            const double *a_t = acc + t * S * 3, *p_t = prev + t * S * 3;
            const char *v_t = valid + t * S;
            if (has_ref)
                for (long s = 0; s < S; s++)
                    max_angle(q_t + 4 * s, (const double *)b[14].buf + 4 * s, best[s]);
            for (long j = 0; j < J; j++) {
                const int ip = pi[j], ic = ci[j];
                const double *qp = q_t + 4 * ip, *qc = q_t + 4 * ic;
                const double tj = tau[t * J + j];
                const double d = x[2 * j] + x[2 * j + 1] * tj;
                const double cz = cos(d), sz = sin(d);
                const int ok = v_t[ip] && v_t[ic] && isfinite(qp[0]) && isfinite(qc[0]);
                if (!ok)
                    continue;
                const double *gp = g_t + 3 * ip, *gc = g_t + 3 * ic;
                const double np_ = sqrt(gp[0] * gp[0] + gp[1] * gp[1] + gp[2] * gp[2]);
                const double nc_ = sqrt(gc[0] * gc[0] + gc[1] * gc[1] + gc[2] * gc[2]);
                const int moving = np_ + nc_ > min_rate;
                double u[3], v[3];
                q_rotate(qp, ax_p + 3 * j, u);
                q_rotate(qc, ax_c + 3 * j, v);
                rot_z(cz, sz, v);
                double jb = 0.0, jp = 0.0, jb2 = 0.0, jp2 = 0.0;
                if (beta_on && moving && (en[j][0] || en[j][1])) {
                    double N[3], Np[3], m[3], mp[3];
                    q_rotate(qc, n_imu + 3 * ic, N);
                    rot_z(cz, sz, N);
                    v_cross(N, v, m);
                    q_rotate(qp, n_imu + 3 * ip, Np);
                    v_cross(Np, u, mp);
                    jb = -(u[0] * m[1] - u[1] * m[0]);
                    jp = -(mp[0] * v[1] - mp[1] * v[0]);
                    jb2 = -(u[0] * m[0] + u[1] * m[1] + u[2] * m[2]);
                    jp2 = -(mp[0] * v[0] + mp[1] * v[1] + mp[2] * v[2]);
                }
                if (moving && en[j][0]) {           /* hinge */
                    const double f = u[0] * v[1] - u[1] * v[0];
                    const double Jd = u[0] * v[0] + u[1] * v[1];
                    const double mag = hypot(u[0], u[1]) * hypot(v[0], v[1]);
                    if (Jd > mh2 && mag > mh2) {
                        const double w = 1.0 / (s_h * (mag > 1e-9 ? mag : 1e-9));
                        const double H[4] = {Jd, rate_state ? Jd * tj : 0.0, jb, jp};
                        const long o = j;
                        chain_add(Y + o * k * k, yv + o * k, rr + o, cnt + o, k, w, f, H);
                    }
                }
                if (moving && en[j][1]) {           /* 2d: no axial rotation */
                    const double f2 = u[0] * v[0] + u[1] * v[1] + u[2] * v[2] - cos2[j];
                    const double J2 = -u[0] * v[1] + u[1] * v[0];
                    if (fabs(J2) > mh) {
                        const double H[4] = {J2, rate_state ? J2 * tj : 0.0, jb2, jp2};
                        const long o = J + j;
                        chain_add(Y + o * k * k, yv + o * k, rr + o, cnt + o, k, w_2d, f2, H);
                    }
                }
                if (en[j][2]) {                     /* joint-centre acceleration */
                    const double *pp = p_t + 3 * ip, *pc = p_t + 3 * ic;
                    double dgp[3], dgc[3], ap[3], ac[3], ua[3], va[3];
                    for (int c = 0; c < 3; c++) {
                        dgp[c] = (gp[c] - pp[c]) * rd;
                        dgc[c] = (gc[c] - pc[c]) * rd;
                    }
                    centre_acc(a_t + 3 * ip, gp, dgp, r_p + 3 * j, ap);
                    centre_acc(a_t + 3 * ic, gc, dgc, r_c + 3 * j, ac);
                    q_rotate(qp, ap, ua);
                    q_rotate(qc, ac, va);
                    rot_z(cz, sz, va);
                    const double fa = ua[0] * va[1] - ua[1] * va[0];
                    const double Ja = ua[0] * va[0] + ua[1] * va[1];
                    const double nu = hypot(ua[0], ua[1]), nv = hypot(va[0], va[1]);
                    if (isfinite(fa) && isfinite(Ja) && nu > min_acc && nv > min_acc
                            && Ja > 0.0) {
                        const double nn = nu * nv;
                        const double w3 = 1.0 / (s_a * (nn > 1e-9 ? nn : 1e-9));
                        const double H[4] = {Ja, rate_state ? Ja * tj : 0.0, 0.0, 0.0};
                        const long o = 2 * J + j;
                        chain_add(Y + o * k * k, yv + o * k, rr + o, cnt + o, k, w3, fa, H);
                    }
                }
            }
        }
        for (long j = 0; j < J; j++) {
            const double ep = 2.0 * atan2(best[pi[j]][0], best[pi[j]][1]);
            const double ec = 2.0 * atan2(best[ci[j]][0], best[ci[j]][1]);
            ex[j] = has_ref ? (ep > ec ? ep : ec) : 0.0;
        }
    }
    for (int i = 0; i <= CH_NB; i++)
        if (got[i])
            PyBuffer_Release(&b[i]);
    if (fail)
        return NULL;
    Py_RETURN_NONE;
}

/* ---------------------------------------------------------------- chain offsets */

static inline double
dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

enum { CO_NB = 18 };

/* ChainCorrector._offset_sums_numpy's sums for the joints of `table` (rows: joint,
 * parent, child, own offset slot or -1): the 2d constraint's slopes on the offset states
 * (Ye (m, K, E), ye (m, E)) and the constraint 'off' (Yo (m, K, K), yo (m, K), ro, no (m,)),
 * K = 4 + E, E = E0 own offsets + nt common tilt states. */
static PyObject *
fast_chain_offsets(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != 21) {
        PyErr_SetString(PyExc_TypeError,
                        "chain_offsets(qa, gyr, valid, tau, x, table, ax_p, ax_c, n_imu, "
                        "cos2, own_imu, tilt, params, Ye, ye, Yo, yo, ro, no, n, shape)");
        return NULL;
    }
    Py_ssize_t n = PyLong_AsSsize_t(args[19]);
    PyObject *shape = args[20];
    if (n < 1 || !PyTuple_Check(shape) || PyTuple_GET_SIZE(shape) != 5) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError,
                            "chain_offsets: n or shape (S, J, m, E0, nt) out of range");
        return NULL;
    }
    long dim[5];
    for (int i = 0; i < 5; i++)
        dim[i] = PyLong_AsLong(PyTuple_GET_ITEM(shape, i));
    if (PyErr_Occurred())
        return NULL;
    const long S = dim[0], J = dim[1], m = dim[2], E0 = dim[3], nt = dim[4];
    const long E = E0 + nt, K = 4 + E;
    if (S < 2 || S > 64 || J < 1 || J > 64 || m < 1 || m > J || E0 < 0 || nt < 0
            || E < 1 || K > 64 || n > PY_SSIZE_T_MAX / (S * 4 * 8)) {
        PyErr_SetString(PyExc_ValueError,
                        "chain_offsets: n or shape (S, J, m, E0, nt) out of range");
        return NULL;
    }
    /* params: min_rate, min_horizontal, sigma_2d, sigma_offset, min_offset_slope,
     * rate_state, offset_from_2d */
    PyObject *pt = args[12];
    if (!PyTuple_Check(pt) || PyTuple_GET_SIZE(pt) != 7) {
        PyErr_SetString(PyExc_TypeError, "chain_offsets: params must be a tuple of 7 floats");
        return NULL;
    }
    double par[7];
    for (int i = 0; i < 7; i++) {
        par[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(pt, i));
        if (par[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    static const char *name[CO_NB] = {"qa", "gyr", "valid", "tau", "x", "table", "ax_p",
                                      "ax_c", "n_imu", "cos2", "own_imu", "tilt", "Ye", "ye",
                                      "Yo", "yo", "ro", "no"};
    const Py_ssize_t size[CO_NB] = {n * S * 4, n * S * 3, n * S, n * J, J * 2, m * 4, J * 3,
                                    J * 3, S * 3, J, E0 * 3, nt * S * 3, m * K * E, m * E,
                                    m * K * K, m * K, m, m};
    Py_buffer b[CO_NB];
    char got[CO_NB] = {0};
    int fail = 0;
    for (int i = 0; i < CO_NB && !fail; i++) {
        const int arg = i < 12 ? i : i + 1;
        fail = get_buf(args[arg], &b[i], size[i], i == 2 ? '?' : 'd', i >= 12, name[i]) < 0;
        got[i] = !fail;
    }
    int jj[64], pi[64], ci[64], oi[64];
    if (!fail) {
        const double *tab = b[5].buf;
        for (long i = 0; i < m && !fail; i++) {
            const double *row = tab + 4 * i;
            const double lo[4] = {0, 0, 0, -1}, hi[4] = {J, S, S, E0};
            for (int c = 0; c < 4; c++)
                if (!(row[c] >= lo[c] && row[c] < hi[c]) || row[c] != floor(row[c]))
                    fail = 1;
            if (fail) {
                PyErr_SetString(PyExc_ValueError, "chain_offsets: table out of range");
                break;
            }
            jj[i] = (int)row[0];
            pi[i] = (int)row[1];
            ci[i] = (int)row[2];
            oi[i] = (int)row[3];
        }
    }
    if (!fail) {
        const double *qa = b[0].buf, *gyr = b[1].buf, *tau = b[3].buf, *x = b[4].buf;
        const char *valid = b[2].buf;
        const double *ax_p = b[6].buf, *ax_c = b[7].buf, *n_imu = b[8].buf;
        const double *cos2 = b[9].buf, *own_imu = b[10].buf, *tilt = b[11].buf;
        double *Ye = b[12].buf, *ye = b[13].buf, *Yo = b[14].buf, *yo = b[15].buf;
        double *ro = b[16].buf, *no = b[17].buf;
        const double min_rate = par[0], mh = par[1], w_2d = 1.0 / (par[2] * par[2]);
        const double w_o = 1.0 / (par[3] * par[3]), slope = par[4];
        const int rate_state = par[5] != 0.0, from_2d = par[6] != 0.0;
        memset(Ye, 0, sizeof(double) * (size_t)(m * K * E));
        memset(ye, 0, sizeof(double) * (size_t)(m * E));
        memset(Yo, 0, sizeof(double) * (size_t)(m * K * K));
        memset(yo, 0, sizeof(double) * (size_t)(m * K));
        memset(ro, 0, sizeof(double) * (size_t)m);
        memset(no, 0, sizeof(double) * (size_t)m);
        double H[64];
        for (Py_ssize_t t = 0; t < n; t++) {
            const double *q_t = qa + t * S * 4, *g_t = gyr + t * S * 3;
            const char *v_t = valid + t * S;
            for (long i = 0; i < m; i++) {
                const int j = jj[i], ip = pi[i], ic = ci[i], o = oi[i];
                const double *qp = q_t + 4 * ip, *qc = q_t + 4 * ic;
                if (!(v_t[ip] && v_t[ic] && isfinite(qp[0]) && isfinite(qc[0])))
                    continue;
                const double *gp = g_t + 3 * ip, *gc = g_t + 3 * ic;
                const double np_ = sqrt(gp[0] * gp[0] + gp[1] * gp[1] + gp[2] * gp[2]);
                const double nc_ = sqrt(gc[0] * gc[0] + gc[1] * gc[1] + gc[2] * gc[2]);
                if (!(np_ + nc_ > min_rate))
                    continue;
                const double tj = tau[t * J + j];
                const double d = x[2 * j] + x[2 * j + 1] * tj;
                const double cz = cos(d), sz = sin(d);
                double u[3], v[3], vu[3], vz[3], gcv[3], gpv[3];
                q_rotate(qp, ax_p + 3 * j, u);
                q_rotate(qc, ax_c + 3 * j, v);
                rot_z(cz, sz, v);
                const double f2 = u[0] * v[0] + u[1] * v[1] + u[2] * v[2] - cos2[j];
                const double J2 = -u[0] * v[1] + u[1] * v[0];
                const int use = fabs(J2) > mh;
                if (!use && o < 0)
                    continue;
                /* every other slope: a segment-turned vector dotted with v x u, that is
                 * the IMU-frame vector dotted with v x u turned back into the IMU frame */
                v_cross(v, u, vu);
                vz[0] = cz * vu[0] + sz * vu[1];
                vz[1] = cz * vu[1] - sz * vu[0];
                vz[2] = vu[2];
                const double qcc[4] = {qc[0], -qc[1], -qc[2], -qc[3]};
                const double qpc[4] = {qp[0], -qp[1], -qp[2], -qp[3]};
                q_rotate(qcc, vz, gcv);
                q_rotate(qpc, vu, gpv);
                for (long a = 0; a < K; a++)
                    H[a] = 0.0;
                H[0] = J2;
                H[1] = rate_state ? J2 * tj : 0.0;
                H[2] = -dot3(gcv, n_imu + 3 * ic);
                H[3] = dot3(gpv, n_imu + 3 * ip);
                if (o >= 0)
                    H[4 + o] = dot3(gcv, own_imu + 3 * o);
                for (long e = 0; e < nt; e++) {
                    const double *te = tilt + e * S * 3;
                    H[4 + E0 + e] = dot3(gcv, te + 3 * ic) - dot3(gpv, te + 3 * ip);
                }
                if (use) {
                    if (from_2d) {
                        double *Yi = Ye + i * K * E, *yi = ye + i * E;
                        for (long a = 0; a < K; a++)
                            for (long e = 0; e < E; e++)
                                Yi[a * E + e] += w_2d * H[a] * H[4 + e];
                        for (long e = 0; e < E; e++)
                            yi[e] += w_2d * H[4 + e] * f2;
                    }
                } else if (fabs(H[4 + o]) > slope) {
                    double *Yi = Yo + i * K * K, *yi = yo + i * K;
                    for (long a = 0; a < K; a++) {
                        for (long c = 0; c < K; c++)
                            Yi[a * K + c] += w_o * H[a] * H[c];
                        yi[a] += w_o * H[a] * f2;
                    }
                    ro[i] += w_o * f2 * f2;
                    no[i] += 1.0;
                }
            }
        }
    }
    for (int i = 0; i < CO_NB; i++)
        if (got[i])
            PyBuffer_Release(&b[i]);
    if (fail)
        return NULL;
    Py_RETURN_NONE;
}

/* ChainCorrector's per-sample step (update_joints without the block measurement and the
 * window's end): the ring of delayed rates, the joints' rest, the correction of the
 * sample (_delta_out), its row of the window's buffer, the moving and resting times; the
 * numpy forms' operations, element by element (the same bits). */
enum { CS_NB = 19 };

static PyObject *
fast_chain_sample(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    (void)mod;
    if (nargs != CS_NB + 2) {
        PyErr_SetString(PyExc_TypeError,
                        "chain_sample(q6, gyr, acc, rest, valid, ring, bq, bg, ba, bp, bv, bt, "
                        "tau, rest_t, x, trusted, plain, pc, out, (S, J, d, W, k, j), dt)");
        return NULL;
    }
    PyObject *shape = args[CS_NB];
    if (!PyTuple_Check(shape) || PyTuple_GET_SIZE(shape) != 6) {
        PyErr_SetString(PyExc_TypeError, "chain_sample: shape must be (S, J, d, W, k, j)");
        return NULL;
    }
    long v[6];
    for (int i = 0; i < 6; i++) {
        v[i] = PyLong_AsLong(PyTuple_GET_ITEM(shape, i));
        if (v[i] == -1 && PyErr_Occurred())
            return NULL;
    }
    const long S = v[0], J = v[1], d = v[2], W = v[3], kr = v[4], jb = v[5];
    const double dt = PyFloat_AsDouble(args[CS_NB + 1]);
    if (dt == -1.0 && PyErr_Occurred())
        return NULL;
    if (S < 1 || S > 64 || J < 1 || J > 64 || d < 1 || d > 1000000 || W < 1 ||
        W > 100000000 || kr < 0 || kr >= d || jb < -1 || jb >= W) {
        PyErr_SetString(PyExc_ValueError, "chain_sample: shape out of range");
        return NULL;
    }
    static const char *name[CS_NB] = {"q6", "gyr", "acc", "rest", "valid", "ring", "bq", "bg",
                                      "ba", "bp", "bv", "bt", "tau", "rest_t", "x", "trusted",
                                      "plain", "pc", "out"};
    const Py_ssize_t size[CS_NB] = {S * 4, S * 3, S * 3, S, S, d * S * 3, W * S * 4,
                                    W * S * 3, W * S * 3, W * S * 3, W * S, W * J, J, J,
                                    J * 2, J, J, J * 2, J};
    static const char fmt[CS_NB] = {'d', 'd', 'd', '?', '?', 'd', 'd', 'd', 'd', 'd', '?',
                                    'd', 'd', 'd', 'd', '?', 'd', 'd', 'd'};
    static const char wr[CS_NB] = {0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 1};
    Py_buffer b[CS_NB];
    int got = 0;
    for (; got < CS_NB; got++)
        if (get_buf(args[got], &b[got], size[got], fmt[got], wr[got], name[got]) < 0)
            break;
    int fail = got < CS_NB;
    int pi[64], ci[64];
    if (!fail) {
        const double *pc = b[17].buf;       /* per joint: parent, child */
        for (long j = 0; j < J && !fail; j++) {
            const double a = pc[2 * j], c = pc[2 * j + 1];
            if (!(a >= 0 && a < S && c >= 0 && c < S) || a != floor(a) || c != floor(c)) {
                PyErr_SetString(PyExc_ValueError, "chain_sample: pc out of range");
                fail = 1;
            }
            pi[j] = (int)a;
            ci[j] = (int)c;
        }
    }
    if (!fail) {
        const double *q6 = b[0].buf, *gyr = b[1].buf, *acc = b[2].buf;
        const char *rest = b[3].buf, *valid = b[4].buf;
        double *ring = (double *)b[5].buf + kr * S * 3;
        double *tau = b[12].buf, *rest_t = b[13].buf, *out = b[18].buf;
        const double *x = b[14].buf, *plain = b[16].buf;
        const char *trusted = b[15].buf;
        /* _delta_out(tau): where(trusted, x0 + x1 tau, plain) */
        for (long j = 0; j < J; j++) {
            const double e = x[2 * j] + x[2 * j + 1] * tau[j];
            out[j] = trusted[j] ? e : plain[j];
        }
        if (jb >= 0) {          /* the sample's row of the buffer; prev: the ring's entry */
            memcpy((double *)b[6].buf + jb * S * 4, q6, (size_t)S * 4 * sizeof(double));
            memcpy((double *)b[7].buf + jb * S * 3, gyr, (size_t)S * 3 * sizeof(double));
            memcpy((double *)b[8].buf + jb * S * 3, acc, (size_t)S * 3 * sizeof(double));
            memcpy((double *)b[9].buf + jb * S * 3, ring, (size_t)S * 3 * sizeof(double));
            memcpy((char *)b[10].buf + jb * S, valid, (size_t)S);
            memcpy((double *)b[11].buf + jb * J, tau, (size_t)J * sizeof(double));
        }
        /* _push: where(valid, gyr, nan) into the ring */
        for (long s = 0; s < S; s++)
            for (int a = 0; a < 3; a++)
                ring[3 * s + a] = valid[s] ? gyr[3 * s + a] : NAN;
        int any = 0;
        for (long s = 0; s < S; s++)
            any |= rest[s] != 0;
        if (!any) {
            for (long j = 0; j < J; j++)
                tau[j] = tau[j] + dt;
        } else {                /* a joint rests when both its IMUs do */
            for (long j = 0; j < J; j++) {
                const int mv = !(rest[pi[j]] && rest[ci[j]]);
                tau[j] = tau[j] + dt * (double)mv;
                rest_t[j] = rest_t[j] + dt * (double)!mv;
            }
        }
    }
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&b[i]);
    if (fail)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef module_methods[] = {
    {"rotate_heading", (PyCFunction)(void (*)(void))fast_rotate_heading, METH_FASTCALL,
     "rotate_heading(c (n,), s (n,), q (n, 4), out (n, 4), n): qz(h) * q into out."},
    {"heading_mounted", (PyCFunction)(void (*)(void))fast_heading_mounted, METH_FASTCALL,
     "heading_mounted(cs (17, 2), q (17, 4), form (17, 8, 4), out (17, 4)): per segment "
     "outer(cs, q).ravel() @ form into out."},
    {"chain_measure", (PyCFunction)(void (*)(void))fast_chain_measure, METH_FASTCALL,
     "chain_measure(qa (n, S, 4), gyr, acc, prev (n, S, 3), valid (n, S) bool, tau (n, J), "
     "x (J, 2), table (J, 5), ax_p, ax_c (J, 3), n_imu (S, 3), cos2 (J,), r_p, r_c (J, 3), "
     "ref (S, 4) or None, params (9 floats), Y (3, J, k, k), y (3, J, k), r, cnt (3, J), "
     "ex (J,), n, (S, J)): ChainCorrector._measure_numpy into Y .. ex."},
    {"chain_offsets", (PyCFunction)(void (*)(void))fast_chain_offsets, METH_FASTCALL,
     "chain_offsets(qa (n, S, 4), gyr (n, S, 3), valid (n, S) bool, tau (n, J), x (J, 2), "
     "table (m, 4), ax_p, ax_c (J, 3), n_imu (S, 3), cos2 (J,), own_imu (E0, 3), "
     "tilt (nt, S, 3), params (7 floats), Ye (m, K, E), ye (m, E), Yo (m, K, K), yo (m, K), "
     "ro, no (m,), n, (S, J, m, E0, nt)): ChainCorrector._offset_sums_numpy's sums."},
    {"chain_sample", (PyCFunction)(void (*)(void))fast_chain_sample, METH_FASTCALL,
     "chain_sample(q6 (S, 4), gyr, acc (S, 3), rest, valid (S,) bool, ring (d, S, 3), "
     "bq (W, S, 4), bg, ba, bp (W, S, 3), bv (W, S) bool, bt (W, J), tau, rest_t (J,), "
     "x (J, 2), trusted (J,) bool, plain (J,), pc (J, 2), out (J,), (S, J, d, W, k, j), dt): "
     "ChainCorrector's per-sample step (see update_joints)."},
    {"feed", (PyCFunction)(void (*)(void))fast_feed, METH_FASTCALL,
     "feed(feeds, get6, get9, q6 (n, 4), q9 (n, 4)): calls update(gyr, acc, mag) of every "
     "(update, gyr, acc, mag) in feeds, then every 6D and every 9D getter, and copies "
     "their quaternions into q6 and q9."},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef fastframe_module = {
    PyModuleDef_HEAD_INIT, "_fastframe",
    "Compiled per-frame kernels of handtrack_ros (optional; see handtrack_ros.core.compiled).",
    -1, module_methods, NULL, NULL, NULL, NULL
};

PyMODINIT_FUNC
PyInit__fastframe(void)
{
    if (PyType_Ready(&FrameKernelType) < 0 || PyType_Ready(&FusionKernelType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&fastframe_module);
    if (m == NULL)
        return NULL;
    Py_INCREF(&FrameKernelType);
    if (PyModule_AddObject(m, "FrameKernel", (PyObject *)&FrameKernelType) < 0) {
        Py_DECREF(&FrameKernelType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&FusionKernelType);
    if (PyModule_AddObject(m, "FusionKernel", (PyObject *)&FusionKernelType) < 0) {
        Py_DECREF(&FusionKernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
