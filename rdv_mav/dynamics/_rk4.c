/* Optional C kernels for the rigid-body model (rdv_mav/dynamics/rigid_body.py).
 *
 * They perform exactly the floating-point operations of the Python reference, in the same
 * order (built with -ffp-contract=off, no fast-math), so results are bit-identical with or
 * without the extension; tests/dynamics/test_fast_kernels.py checks that.
 *
 *   rk4_step(state13, u, tau3, dt, f_ext3, tau_ext3, params) -> state13
 *   rate_substeps(state13, n, h, thrust_cmd, w_cmd3, gyro_offset3, rate_k, torque_mode, tau_cmd3,
 *                 lag_b, u_act, tau_act3, f_ext3, tau_ext3, max_thrust, max_torque, params)
 *       -> (state13, u_act, tau_act3, ok)
 *   params = (J9, Jinv9, inv_m, g)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

typedef struct { double J[9], Ji[9], im, g; } Params;

static int get_doubles(PyObject *seq, double *out, Py_ssize_t n, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        Py_DECREF(fast);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd numbers", what, n);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(items[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) { Py_DECREF(fast); return -1; }
    }
    Py_DECREF(fast);
    return 0;
}

static int get_params(PyObject *p, Params *P) {
    if (!PyTuple_Check(p) || PyTuple_GET_SIZE(p) != 4) {
        PyErr_SetString(PyExc_ValueError, "params: expected (J9, Jinv9, inv_m, g)");
        return -1;
    }
    if (get_doubles(PyTuple_GET_ITEM(p, 0), P->J, 9, "J") < 0) return -1;
    if (get_doubles(PyTuple_GET_ITEM(p, 1), P->Ji, 9, "Jinv") < 0) return -1;
    P->im = PyFloat_AsDouble(PyTuple_GET_ITEM(p, 2));
    P->g = PyFloat_AsDouble(PyTuple_GET_ITEM(p, 3));
    if (PyErr_Occurred()) return -1;
    return 0;
}

static void wdot(const Params *P, const double m[3], double a, double b, double c, double out[3]) {
    const double *J = P->J, *Ji = P->Ji;
    double Jw0 = J[0] * a + J[1] * b + J[2] * c;
    double Jw1 = J[3] * a + J[4] * b + J[5] * c;
    double Jw2 = J[6] * a + J[7] * b + J[8] * c;
    double n0 = m[0] - (b * Jw2 - c * Jw1);
    double n1 = m[1] - (c * Jw0 - a * Jw2);
    double n2 = m[2] - (a * Jw1 - b * Jw0);
    out[0] = Ji[0] * n0 + Ji[1] * n1 + Ji[2] * n2;
    out[1] = Ji[3] * n0 + Ji[4] * n1 + Ji[5] * n2;
    out[2] = Ji[6] * n0 + Ji[7] * n1 + Ji[8] * n2;
}

static void acc(const Params *P, double fx, double fy, double fz, double um,
                double pw, double px, double py, double pz, double out[3]) {
    double k = 2.0 / (pw * pw + px * px + py * py + pz * pz);
    out[0] = fx - um * k * (px * pz + pw * py);
    out[1] = fy - um * k * (py * pz - pw * px);
    out[2] = P->g + fz - um * (1.0 - k * (px * px + py * py));
}

static void qdot(double pw, double px, double py, double pz, double a, double b, double c, double out[4]) {
    out[0] = 0.5 * (-px * a - py * b - pz * c);
    out[1] = 0.5 * (pw * a + py * c - pz * b);
    out[2] = 0.5 * (pw * b - px * c + pz * a);
    out[3] = 0.5 * (pw * c + px * b - py * a);
}

/* Mirrors RigidBody.step. */
static void rk4(const Params *P, const double s[13], double u, const double tau[3], double dt,
                const double f_ext[3], const double tau_ext[3], double out[13]) {
    double x0 = s[0], x1 = s[1], x2 = s[2], v0 = s[3], v1 = s[4], v2 = s[5];
    double qw = s[6], qx = s[7], qy = s[8], qz = s[9], w0 = s[10], w1 = s[11], w2 = s[12];
    double m[3] = {tau[0] + tau_ext[0], tau[1] + tau_ext[1], tau[2] + tau_ext[2]};
    double im = P->im;
    double fx = f_ext[0] * im, fy = f_ext[1] * im, fz = f_ext[2] * im;
    double um = u * im;
    double h2 = 0.5 * dt;
    double W1[3], Q1[4], A1[3], W2[3], Q2[4], A2[3], W3[3], Q3[4], A3[3], W4[3], Q4[4], A4[3];
    wdot(P, m, w0, w1, w2, W1);
    qdot(qw, qx, qy, qz, w0, w1, w2, Q1);
    acc(P, fx, fy, fz, um, qw, qx, qy, qz, A1);
    double a2 = w0 + h2 * W1[0], b2 = w1 + h2 * W1[1], c2 = w2 + h2 * W1[2];
    double pw2 = qw + h2 * Q1[0], px2 = qx + h2 * Q1[1], py2 = qy + h2 * Q1[2], pz2 = qz + h2 * Q1[3];
    double V2[3] = {v0 + h2 * A1[0], v1 + h2 * A1[1], v2 + h2 * A1[2]};
    wdot(P, m, a2, b2, c2, W2);
    qdot(pw2, px2, py2, pz2, a2, b2, c2, Q2);
    acc(P, fx, fy, fz, um, pw2, px2, py2, pz2, A2);
    double a3 = w0 + h2 * W2[0], b3 = w1 + h2 * W2[1], c3 = w2 + h2 * W2[2];
    double pw3 = qw + h2 * Q2[0], px3 = qx + h2 * Q2[1], py3 = qy + h2 * Q2[2], pz3 = qz + h2 * Q2[3];
    double V3[3] = {v0 + h2 * A2[0], v1 + h2 * A2[1], v2 + h2 * A2[2]};
    wdot(P, m, a3, b3, c3, W3);
    qdot(pw3, px3, py3, pz3, a3, b3, c3, Q3);
    acc(P, fx, fy, fz, um, pw3, px3, py3, pz3, A3);
    double a4 = w0 + dt * W3[0], b4 = w1 + dt * W3[1], c4 = w2 + dt * W3[2];
    double pw4 = qw + dt * Q3[0], px4 = qx + dt * Q3[1], py4 = qy + dt * Q3[2], pz4 = qz + dt * Q3[3];
    double V4[3] = {v0 + dt * A3[0], v1 + dt * A3[1], v2 + dt * A3[2]};
    wdot(P, m, a4, b4, c4, W4);
    qdot(pw4, px4, py4, pz4, a4, b4, c4, Q4);
    acc(P, fx, fy, fz, um, pw4, px4, py4, pz4, A4);
    double h6 = dt / 6.0;
    double nw = qw + h6 * (Q1[0] + 2.0 * (Q2[0] + Q3[0]) + Q4[0]);
    double nx = qx + h6 * (Q1[1] + 2.0 * (Q2[1] + Q3[1]) + Q4[1]);
    double ny = qy + h6 * (Q1[2] + 2.0 * (Q2[2] + Q3[2]) + Q4[2]);
    double nz = qz + h6 * (Q1[3] + 2.0 * (Q2[3] + Q3[3]) + Q4[3]);
    double qn = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
    out[0] = x0 + h6 * (v0 + 2.0 * (V2[0] + V3[0]) + V4[0]);
    out[1] = x1 + h6 * (v1 + 2.0 * (V2[1] + V3[1]) + V4[1]);
    out[2] = x2 + h6 * (v2 + 2.0 * (V2[2] + V3[2]) + V4[2]);
    out[3] = v0 + h6 * (A1[0] + 2.0 * (A2[0] + A3[0]) + A4[0]);
    out[4] = v1 + h6 * (A1[1] + 2.0 * (A2[1] + A3[1]) + A4[1]);
    out[5] = v2 + h6 * (A1[2] + 2.0 * (A2[2] + A3[2]) + A4[2]);
    out[6] = nw * qn;
    out[7] = nx * qn;
    out[8] = ny * qn;
    out[9] = nz * qn;
    out[10] = w0 + h6 * (W1[0] + 2.0 * (W2[0] + W3[0]) + W4[0]);
    out[11] = w1 + h6 * (W1[1] + 2.0 * (W2[1] + W3[1]) + W4[1]);
    out[12] = w2 + h6 * (W1[2] + 2.0 * (W2[2] + W3[2]) + W4[2]);
}

static PyObject *pack(const double *v, int n) {
    PyObject *t = PyTuple_New(n);
    if (!t) return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) { Py_DECREF(t); return NULL; }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

static PyObject *py_rk4_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 7) { PyErr_SetString(PyExc_TypeError, "rk4_step takes 7 arguments"); return NULL; }
    double s[13], tau[3], fe[3], te[3], out[13];
    Params P;
    if (get_doubles(args[0], s, 13, "state") < 0) return NULL;
    double u = PyFloat_AsDouble(args[1]);
    if (PyErr_Occurred()) return NULL;
    if (get_doubles(args[2], tau, 3, "tau") < 0) return NULL;
    double dt = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred()) return NULL;
    if (get_doubles(args[4], fe, 3, "f_ext") < 0) return NULL;
    if (get_doubles(args[5], te, 3, "tau_ext") < 0) return NULL;
    if (get_params(args[6], &P) < 0) return NULL;
    rk4(&P, s, u, tau, dt, fe, te, out);
    return pack(out, 13);
}

static inline double pymax(double a, double b) { return (b > a) ? b : a; }  /* Python max(a, b) */
static inline double pymin(double a, double b) { return (b < a) ? b : a; }  /* Python min(a, b) */

/* Mirrors SimVehicle.step for n substeps with a held setpoint and held disturbances. */
static PyObject *py_rate_substeps(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 17) { PyErr_SetString(PyExc_TypeError, "rate_substeps takes 17 arguments"); return NULL; }
    double s[13], wc[3], go[3], tc[3], ta[3], fe[3], te[3];
    Params P;
    if (get_doubles(args[0], s, 13, "state") < 0) return NULL;
    long n = PyLong_AsLong(args[1]);
    double h = PyFloat_AsDouble(args[2]);
    double thrust_cmd = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred()) return NULL;
    if (get_doubles(args[4], wc, 3, "w_cmd") < 0) return NULL;
    if (get_doubles(args[5], go, 3, "gyro_offset") < 0) return NULL;
    double k = PyFloat_AsDouble(args[6]);
    int torque_mode = PyObject_IsTrue(args[7]);
    if (get_doubles(args[8], tc, 3, "tau_cmd") < 0) return NULL;
    double lag_b = PyFloat_AsDouble(args[9]);
    double u_act = PyFloat_AsDouble(args[10]);
    if (PyErr_Occurred()) return NULL;
    if (get_doubles(args[11], ta, 3, "tau_act") < 0) return NULL;
    if (get_doubles(args[12], fe, 3, "f_ext") < 0) return NULL;
    if (get_doubles(args[13], te, 3, "tau_ext") < 0) return NULL;
    double max_thrust = PyFloat_AsDouble(args[14]);
    double mt = PyFloat_AsDouble(args[15]);
    if (PyErr_Occurred()) return NULL;
    if (get_params(args[16], &P) < 0) return NULL;
    const double *J = P.J;
    int ok = 1;
    double out[13];
    for (long step = 0; step < n; step++) {
        double tau[3];
        if (torque_mode) {
            tau[0] = tc[0]; tau[1] = tc[1]; tau[2] = tc[2];
        } else {
            double g0 = s[10] + go[0], g1 = s[11] + go[1], g2 = s[12] + go[2];
            double e0 = k * (wc[0] - g0), e1 = k * (wc[1] - g1), e2 = k * (wc[2] - g2);
            double Jw0 = J[0] * g0 + J[1] * g1 + J[2] * g2;
            double Jw1 = J[3] * g0 + J[4] * g1 + J[5] * g2;
            double Jw2 = J[6] * g0 + J[7] * g1 + J[8] * g2;
            tau[0] = J[0] * e0 + J[1] * e1 + J[2] * e2 + g1 * Jw2 - g2 * Jw1;
            tau[1] = J[3] * e0 + J[4] * e1 + J[5] * e2 + g2 * Jw0 - g0 * Jw2;
            tau[2] = J[6] * e0 + J[7] * e1 + J[8] * e2 + g0 * Jw1 - g1 * Jw0;
        }
        double u = pymin(pymax(thrust_cmd, 0.0), max_thrust);
        for (int i = 0; i < 3; i++) tau[i] = pymin(pymax(tau[i], -mt), mt);
        if (lag_b >= 0.0) {
            u_act += lag_b * (u - u_act);
            for (int i = 0; i < 3; i++) ta[i] = ta[i] + lag_b * (tau[i] - ta[i]);
        } else {
            u_act = u;
            ta[0] = tau[0]; ta[1] = tau[1]; ta[2] = tau[2];
        }
        rk4(&P, s, u_act, ta, h, fe, te, out);
        double sum = 0.0;
        for (int i = 0; i < 13; i++) sum += out[i];
        if (!isfinite(sum)) { ok = 0; break; }
        for (int i = 0; i < 13; i++) s[i] = out[i];
    }
    PyObject *st = pack(s, 13), *tt = pack(ta, 3);
    if (!st || !tt) { Py_XDECREF(st); Py_XDECREF(tt); return NULL; }
    return Py_BuildValue("(NdNO)", st, u_act, tt, ok ? Py_True : Py_False);
}

static PyMethodDef methods[] = {
    {"rk4_step", (PyCFunction)(void (*)(void))py_rk4_step, METH_FASTCALL, "RigidBody.step in C (bit-identical)."},
    {"rate_substeps", (PyCFunction)(void (*)(void))py_rate_substeps, METH_FASTCALL,
     "SimVehicle.step repeated n times with held inputs, in C (bit-identical)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_rk4", "C kernels of the rigid-body model.", -1, methods};

PyMODINIT_FUNC PyInit__rk4(void) { return PyModule_Create(&module); }
