/* Per-step MPC arithmetic in C: the glue between the builders' dense matrices and DAQP.
 *
 * What: five functions on float64 buffers (numpy arrays, read through the buffer protocol, so no
 * numpy headers are needed to build):
 *   grasp_matrix(positions, frames, G[, H])  G of Eq. 1 (moments in N·cm about the centroid), and
 *                                            optionally H = 2 GᵀG (the balance test's Hessian);
 *   wrench(G, f, out) -> (‖w̄‖, ‖G f‖²)       the normalized wrench of Eq. 2 into `out` (6);
 *   condense(...) -> equality signature      the MPC QP over [u; f] with f = f_t − B u substituted
 *                                            and pinned increments dropped (see daqp_backend.py);
 *   expand(...) -> objective                 the condensed solution back to x = [u; f], and its cost.
 *
 * Why by hand: these are a few thousand flops on matrices of at most a few hundred rows, which numpy
 * does in dozens of calls costing microseconds each (more than the arithmetic, and far more with cold
 * caches between control steps). One C call each takes that glue from ≈ 0.2 ms to a few µs per step.
 * No library offers them: they are this controller's own formulas. Every function has a numpy twin
 * (coorgrasp_rt/kernels.py) used when this module is not built, and the tests hold the two equal.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define ARM_CM_PER_M 100.0

typedef struct {
    Py_buffer view;
    int held;
} Buf;

static void release(Buf *b) {
    if (b->held) {
        PyBuffer_Release(&b->view);
        b->held = 0;
    }
}

/* A C-contiguous buffer of `itemsize`-byte items with format `fmt` ('d' float64, 'q'/'l' int64). */
static int get_buffer(PyObject *obj, Buf *b, int writable, const char *name, char kind) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: needs a C-contiguous%s array", name, writable ? " writable" : "");
        return -1;
    }
    b->held = 1;
    const char *f = b->view.format ? b->view.format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    int ok = kind == 'd' ? (f[0] == 'd' && f[1] == 0 && b->view.itemsize == 8)
                         : ((f[0] == 'q' || f[0] == 'l') && f[1] == 0 && b->view.itemsize == 8);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: needs %s items, got format '%s'", name, kind == 'd' ? "float64" : "int64", f);
        release(b);
        return -1;
    }
    return 0;
}

static Py_ssize_t count(const Buf *b) { return b->view.len / 8; }

static int need(Py_ssize_t have, Py_ssize_t want, const char *name) {
    if (have != want) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values, got %zd", name, want, have);
        return -1;
    }
    return 0;
}

/* grasp_matrix(positions (m,3), frames (m,3,3) rows [n;d;e], G out (6,3m), H out (3m,3m) or None) */
static PyObject *grasp_matrix(PyObject *self, PyObject *args) {
    PyObject *po, *ro, *go, *ho = Py_None;
    Buf p = {0}, r = {0}, g = {0}, h = {0};
    PyObject *result = NULL;
    if (!PyArg_ParseTuple(args, "OOO|O", &po, &ro, &go, &ho)) return NULL;
    if (get_buffer(po, &p, 0, "positions", 'd') || get_buffer(ro, &r, 0, "frames", 'd') ||
        get_buffer(go, &g, 1, "G", 'd'))
        goto done;
    Py_ssize_t m = count(&p) / 3;
    if (need(count(&p), 3 * m, "positions") || need(count(&r), 9 * m, "frames") || need(count(&g), 18 * m, "G"))
        goto done;
    if (ho != Py_None && (get_buffer(ho, &h, 1, "H", 'd') || need(count(&h), 9 * m * m, "H"))) goto done;
    const double *P = p.view.buf, *R = r.view.buf;
    double *G = g.view.buf;
    Py_ssize_t cols = 3 * m;
    double c[3] = {0.0, 0.0, 0.0};
    for (Py_ssize_t i = 0; i < m; i++)
        for (int k = 0; k < 3; k++) c[k] += P[3 * i + k];
    for (int k = 0; k < 3; k++) c[k] = m ? c[k] / (double)m : 0.0;
    for (Py_ssize_t i = 0; i < m; i++) {
        double a0 = (P[3 * i] - c[0]) * ARM_CM_PER_M, a1 = (P[3 * i + 1] - c[1]) * ARM_CM_PER_M,
               a2 = (P[3 * i + 2] - c[2]) * ARM_CM_PER_M;
        for (int k = 0; k < 3; k++) { /* column 3i+k: frame row k of contact i, and the arm × it */
            const double *v = R + 9 * i + 3 * k;
            Py_ssize_t col = 3 * i + k;
            G[0 * cols + col] = v[0];
            G[1 * cols + col] = v[1];
            G[2 * cols + col] = v[2];
            G[3 * cols + col] = a1 * v[2] - a2 * v[1];
            G[4 * cols + col] = a2 * v[0] - a0 * v[2];
            G[5 * cols + col] = a0 * v[1] - a1 * v[0];
        }
    }
    if (h.held) {
        double *H = h.view.buf;
        for (Py_ssize_t a = 0; a < cols; a++)
            for (Py_ssize_t b = a; b < cols; b++) {
                double s = 0.0;
                for (int row = 0; row < 6; row++) s += G[row * cols + a] * G[row * cols + b];
                H[a * cols + b] = H[b * cols + a] = 2.0 * s;
            }
    }
    result = Py_NewRef(Py_None);
done:
    release(&p);
    release(&r);
    release(&g);
    release(&h);
    return result;
}

/* wrench(G (6,3m), f (3m), out (6)) -> (‖w̄‖, ‖G f‖²); a part with no force (or no moment) is 0. */
static PyObject *wrench(PyObject *self, PyObject *args) {
    PyObject *go, *fo, *oo;
    Buf g = {0}, f = {0}, o = {0};
    PyObject *result = NULL;
    if (!PyArg_ParseTuple(args, "OOO", &go, &fo, &oo)) return NULL;
    if (get_buffer(go, &g, 0, "G", 'd') || get_buffer(fo, &f, 0, "forces", 'd') ||
        get_buffer(oo, &o, 1, "out", 'd'))
        goto done;
    Py_ssize_t m = count(&f) / 3;
    if (need(count(&f), 3 * m, "forces") || need(count(&g), 18 * m, "G") || need(count(&o), 6, "out")) goto done;
    const double *G = g.view.buf, *F = f.view.buf;
    double *w = o.view.buf, total[6] = {0}, denominator[2] = {0.0, 0.0};
    Py_ssize_t cols = 3 * m;
    for (Py_ssize_t i = 0; i < m; i++) {
        double part[6];
        for (int row = 0; row < 6; row++) {
            const double *gr = G + row * cols + 3 * i;
            part[row] = gr[0] * F[3 * i] + gr[1] * F[3 * i + 1] + gr[2] * F[3 * i + 2];
            total[row] += part[row];
        }
        denominator[0] += sqrt(part[0] * part[0] + part[1] * part[1] + part[2] * part[2]);
        denominator[1] += sqrt(part[3] * part[3] + part[4] * part[4] + part[5] * part[5]);
    }
    double objective = 0.0, norm2 = 0.0;
    for (int row = 0; row < 6; row++) {
        objective += total[row] * total[row];
        double d = denominator[row / 3];
        w[row] = d > 1e-12 ? total[row] / d : 0.0;
        norm2 += w[row] * w[row];
    }
    result = Py_BuildValue("(dd)", sqrt(norm2), objective);
done:
    release(&g);
    release(&f);
    release(&o);
    return result;
}

/* condense(P (N,N), q (N), A (R,N), l (R), u (R), n, free (nf), fixed (nx), H (nf,nf), g (nf),
 *          Ac (rf,nf), upper (nf+rf), lower (nf+rf)) -> equality signature
 * Rows of A: [0, 3m) dynamics f + B u = f_t (B = −K_s J, their u part), [3m, 3m+n) the joint box
 * (identity on u), [3m+n, R) rows on f alone. N = n + 3m, rf = R − 3m − n. */
static PyObject *condense(PyObject *self, PyObject *args) {
    PyObject *obj[13];
    Py_ssize_t n;
    Buf b[13];
    memset(b, 0, sizeof(b));
    double *scratch = NULL;
    PyObject *result = NULL;
    if (!PyArg_ParseTuple(args, "OOOOOnOOOOOOO", &obj[0], &obj[1], &obj[2], &obj[3], &obj[4], &n, &obj[5], &obj[6],
                          &obj[7], &obj[8], &obj[9], &obj[10], &obj[11]))
        return NULL;
    static const char *names[12] = {"P", "q", "A", "l", "u", "free", "fixed", "H", "g", "Ac", "upper", "lower"};
    static const char kinds[12] = {'d', 'd', 'd', 'd', 'd', 'q', 'q', 'd', 'd', 'd', 'd', 'd'};
    for (int k = 0; k < 12; k++)
        if (get_buffer(obj[k], &b[k], k >= 7, names[k], kinds[k])) goto done;
    Py_ssize_t N = count(&b[1]), R = count(&b[3]), nf = count(&b[5]), nx = count(&b[6]);
    Py_ssize_t m = (N - n) / 3, dyn = 3 * m, first = 3 * m + n, rf = R - first;
    if (n < 0 || N < n || (N - n) % 3 || rf < 0 || nf + nx != n) {
        PyErr_Format(PyExc_ValueError, "condense: inconsistent sizes (N %zd, n %zd, R %zd, free %zd, fixed %zd)", N, n,
                     R, nf, nx);
        goto done;
    }
    if (need(count(&b[0]), N * N, "P") || need(count(&b[2]), R * N, "A") || need(count(&b[4]), R, "u") ||
        need(count(&b[7]), nf * nf, "H") || need(count(&b[8]), nf, "g") || need(count(&b[9]), rf * nf, "Ac") ||
        need(count(&b[10]), nf + rf, "upper") || need(count(&b[11]), nf + rf, "lower"))
        goto done;
    const double *P = b[0].view.buf, *q = b[1].view.buf, *A = b[2].view.buf, *l = b[3].view.buf, *u = b[4].view.buf;
    const long long *fr = b[5].view.buf, *fx = b[6].view.buf;
    double *H = b[7].view.buf, *g = b[8].view.buf, *Ac = b[9].view.buf, *up = b[10].view.buf, *lo = b[11].view.buf;
    for (Py_ssize_t k = 0; k < nf; k++)
        if (fr[k] < 0 || fr[k] >= n) { PyErr_SetString(PyExc_ValueError, "condense: free index out of range"); goto done; }
    for (Py_ssize_t k = 0; k < nx; k++)
        if (fx[k] < 0 || fx[k] >= n) { PyErr_SetString(PyExc_ValueError, "condense: fixed index out of range"); goto done; }
    /* scratch: BF (dyn × nf), W = P_ff BF (dyn × nf), f0 (dyn), pf (dyn) */
    scratch = PyMem_Malloc(sizeof(double) * (size_t)(2 * dyn * nf + 2 * dyn + 1));
    if (!scratch) { PyErr_NoMemory(); goto done; }
    double *BF = scratch, *W = BF + dyn * nf, *f0 = W + dyn * nf, *pf = f0 + dyn;
    for (Py_ssize_t i = 0; i < dyn; i++) {
        const double *row = A + i * N;
        double v = l[i];
        for (Py_ssize_t k = 0; k < nx; k++) {
            double fixed_u = l[dyn + fx[k]];
            if (fixed_u != 0.0) v -= row[fx[k]] * fixed_u;
        }
        f0[i] = v;
        for (Py_ssize_t c = 0; c < nf; c++) BF[i * nf + c] = row[fr[c]];
    }
    /* W = P_ff BF, pf = P_ff f0 + q_f (P_ff is the lower-right block of P; zeros skipped) */
    memset(W, 0, sizeof(double) * (size_t)(dyn * nf));
    for (Py_ssize_t i = 0; i < dyn; i++) {
        const double *prow = P + (n + i) * N + n;
        double s = q[n + i];
        for (Py_ssize_t j = 0; j < dyn; j++) {
            double pij = prow[j];
            if (pij == 0.0) continue;
            s += pij * f0[j];
            const double *bj = BF + j * nf;
            double *wi = W + i * nf;
            for (Py_ssize_t c = 0; c < nf; c++) wi[c] += pij * bj[c];
        }
        pf[i] = s;
    }
    /* H = P_uu,FF + BFᵀ W, g = q_F − BFᵀ pf */
    for (Py_ssize_t a = 0; a < nf; a++) {
        const double *puu = P + fr[a] * N;
        double s = q[fr[a]];
        for (Py_ssize_t i = 0; i < dyn; i++) s -= BF[i * nf + a] * pf[i];
        g[a] = s;
        for (Py_ssize_t c = a; c < nf; c++) {
            double h = puu[fr[c]];
            for (Py_ssize_t i = 0; i < dyn; i++) h += BF[i * nf + a] * W[i * nf + c];
            H[a * nf + c] = h;
        }
        for (Py_ssize_t c = 0; c < a; c++) H[a * nf + c] = H[c * nf + a];
        up[a] = u[dyn + fr[a]];
        lo[a] = l[dyn + fr[a]];
    }
    /* rows on f alone: l_r ≤ A_f f ≤ u_r with f = f0 − BF u_F  ⟺  A_f f0 − u_r ≤ (A_f BF) u_F ≤ A_f f0 − l_r */
    for (Py_ssize_t r = 0; r < rf; r++) {
        const double *arow = A + (first + r) * N + n;
        double *out = Ac + r * nf, at = 0.0;
        memset(out, 0, sizeof(double) * (size_t)nf);
        for (Py_ssize_t j = 0; j < dyn; j++) {
            double a = arow[j];
            if (a == 0.0) continue;
            at += a * f0[j];
            const double *bj = BF + j * nf;
            for (Py_ssize_t c = 0; c < nf; c++) out[c] += a * bj[c];
        }
        up[nf + r] = at - l[first + r];
        lo[nf + r] = at - u[first + r];
    }
    unsigned long long signature = 1469598103934665603ULL; /* FNV-1a over the equality rows' indices */
    for (Py_ssize_t k = 0; k < nf + rf; k++)
        if (up[k] <= lo[k]) {
            signature ^= (unsigned long long)(k + 1);
            signature *= 1099511628211ULL;
        }
    result = PyLong_FromUnsignedLongLong(signature);
done:
    PyMem_Free(scratch);
    for (int k = 0; k < 12; k++) release(&b[k]);
    return result;
}

/* expand(x_free (nf), free (nf), fixed (nx), A (R,N), l (R), u (R), P (N,N), q (N), constant, n, x out (N))
 * -> objective. u_F clipped into its box, pinned increments at their bound, f = f_t − B u exactly.
 * A non-finite x_free gives a NaN objective (the caller's failure test). */
static PyObject *expand(PyObject *self, PyObject *args) {
    PyObject *obj[10];
    double constant;
    Py_ssize_t n;
    Buf b[10];
    memset(b, 0, sizeof(b));
    PyObject *result = NULL;
    if (!PyArg_ParseTuple(args, "OOOOOOOOdnO", &obj[0], &obj[1], &obj[2], &obj[3], &obj[4], &obj[5], &obj[6], &obj[7],
                          &constant, &n, &obj[8]))
        return NULL;
    static const char *names[9] = {"x_free", "free", "fixed", "A", "l", "u", "P", "q", "x"};
    static const char kinds[9] = {'d', 'q', 'q', 'd', 'd', 'd', 'd', 'd', 'd'};
    for (int k = 0; k < 9; k++)
        if (get_buffer(obj[k], &b[k], k == 8, names[k], kinds[k])) goto done;
    Py_ssize_t nf = count(&b[1]), nx = count(&b[2]), N = count(&b[7]), R = count(&b[4]);
    Py_ssize_t dyn = N - n;
    if (n < 0 || dyn < 0 || nf + nx != n || R < dyn + n) {
        PyErr_SetString(PyExc_ValueError, "expand: inconsistent sizes");
        goto done;
    }
    if (need(count(&b[0]), nf, "x_free") || need(count(&b[3]), R * N, "A") || need(count(&b[5]), R, "u") ||
        need(count(&b[6]), N * N, "P") || need(count(&b[8]), N, "x"))
        goto done;
    const double *xf = b[0].view.buf, *A = b[3].view.buf, *l = b[4].view.buf, *u = b[5].view.buf, *P = b[6].view.buf,
                 *q = b[7].view.buf;
    const long long *fr = b[1].view.buf, *fx = b[2].view.buf;
    double *x = b[8].view.buf;
    int finite = 1;
    for (Py_ssize_t k = 0; k < nx; k++) {
        if (fx[k] < 0 || fx[k] >= n) { PyErr_SetString(PyExc_ValueError, "expand: fixed index out of range"); goto done; }
        x[fx[k]] = l[dyn + fx[k]];
    }
    for (Py_ssize_t a = 0; a < nf; a++) {
        if (fr[a] < 0 || fr[a] >= n) { PyErr_SetString(PyExc_ValueError, "expand: free index out of range"); goto done; }
        double v = xf[a], lo = l[dyn + fr[a]], hi = u[dyn + fr[a]];
        if (!isfinite(v)) finite = 0;
        x[fr[a]] = v < lo ? lo : (v > hi ? hi : v);
    }
    for (Py_ssize_t i = 0; i < dyn; i++) {
        const double *row = A + i * N;
        double f = l[i];
        for (Py_ssize_t j = 0; j < n; j++) f -= row[j] * x[j];
        x[n + i] = f;
    }
    double objective = constant;
    for (Py_ssize_t i = 0; i < N; i++) {
        const double *prow = P + i * N;
        double s = 0.0;
        for (Py_ssize_t j = 0; j < N; j++) s += prow[j] * x[j];
        objective += x[i] * (0.5 * s + q[i]);
    }
    result = PyFloat_FromDouble(finite ? objective : NAN);
done:
    for (int k = 0; k < 9; k++) release(&b[k]);
    return result;
}

static PyMethodDef methods[] = {
    {"grasp_matrix", grasp_matrix, METH_VARARGS, "grasp_matrix(positions, frames, G[, H]): G of Eq. 1 (N·cm), H = 2GᵀG"},
    {"wrench", wrench, METH_VARARGS, "wrench(G, f, out) -> (‖w̄‖, ‖Gf‖²): the normalized wrench of Eq. 2 into out"},
    {"condense", condense, METH_VARARGS, "condense(P, q, A, l, u, n, free, fixed, H, g, Ac, upper, lower) -> signature"},
    {"expand", expand, METH_VARARGS, "expand(x_free, free, fixed, A, l, u, P, q, constant, n, x) -> objective"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", "Per-step MPC arithmetic (see _kernels.c).", -1,
                                    methods};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
