/* qpdual._kernels: the roll-out's per-tick arithmetic (skills and controller) in C.
 *
 * The same mathematics as the pure-Python path, which stays the specification and the
 * fallback (tests/control/test_kernels.py and tests/skills/test_dmp_kernels.py check both
 * give the same QP, commands, references and roll-outs to 1e-12):
 *
 *   Composer        PinocchioQPBackend.compose: the hands' poses and Jacobians from q
 *                   (its own kinematics of the revolute joint tree, compose_at), q
 *                   projected into the limits, the stacked limits, and the fused QP of
 *                   one tick (hand tasks, closed chain rows, soft relative task, posture,
 *                   damping) into the backend's buffers: rows B J, right-hand sides,
 *                   H = A^T A, c = b A.
 *   stacked_limits  StackedLimits.compute: braking-aware position, velocity and linear
 *                   row bounds.
 *   SafetyFilter    DualArmController._safety_filter (anti-jump, exact box, the row
 *                   projection of qp.project_velocity, position reference).
 *   references      the tail of DualArmController._update_references: hand references
 *                   from the object pose and eq:merge twists, and the relative target.
 *   pose_errors     the status' tracking-error norms of two hand poses.
 *   placo_targets   PlacoBackend._targets: the PlaCo backend's task targets (measured
 *                   poses moved by backend (a)'s commanded twists) and status norms.
 *   dmp_step        DMP.step (eq:dmp_1_c, eq:canonicalsystem, the tabulated eq:dmp_rbf
 *                   forcing term) on the DMP's own float lists.
 *   oa_coupling     ObstacleCoupling.coupling (eq:oa_main) in 3-D.
 *   Clearance       ObstacleClearance.fill: the obstacle rows of the QP.
 *   SelfCollision   SelfCollisionAvoidance.fill: the self-collision rows of the QP.
 *   finite_joint_vectors, finite_array, finite_obstacles  the fast paths of the
 *                   controller's input checks (joints, sensors, obstacle rows).
 *   add_difference  the object reference moved by a skill's pose change.
 *   DenseQP         the QP solver "goldfarb_idnani" (qpdual.control.qp): the dual active-set
 *                   method of Goldfarb and Idnani on the QPProblem's buffers.
 *
 * Arrays cross by the buffer protocol (float64; any strides for read-only matrices, unit
 * stride along the last axis for outputs). Composer and SafetyFilter hold their fixed
 * buffers for their lifetime, so a tick passes only what changes. Nothing is allocated
 * per call; no Python object is created except the return value. Shapes are checked: a wrong one raises ValueError naming the
 * argument.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>
#include <float.h>

#define KERNELS_ABI 10
#define MAX_VIEWS 24
/* at most this many joints in a model (stack buffers are sized by it) */
#define MAX_N 64
#define MAX_KB 24

typedef struct {
    Py_buffer views[MAX_VIEWS];
    int count;
} Views;

typedef struct {
    double *p;
    Py_ssize_t rows, cols, rs, cs; /* strides in elements */
} Mat;

static void release_views(Views *v) {
    for (int i = 0; i < v->count; i++) PyBuffer_Release(&v->views[i]);
    v->count = 0;
}

/* A float64 array of the given shape (cols = -1: 1-D of length rows). */
static int get_array(Views *v, PyObject *obj, const char *name, Py_ssize_t rows,
                     Py_ssize_t cols, int writable, Mat *out) {
    if (v->count >= MAX_VIEWS) {
        PyErr_SetString(PyExc_RuntimeError, "_kernels: too many arrays");
        return -1;
    }
    Py_buffer *b = &v->views[v->count];
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: expected a %sfloat64 array", name,
                     writable ? "writable " : "");
        return -1;
    }
    v->count++;
    if (b->itemsize != 8 || b->format == NULL || strcmp(b->format, "d") != 0) {
        PyErr_Format(PyExc_ValueError, "%s: expected float64 items", name);
        return -1;
    }
    int ndim = cols < 0 ? 1 : 2;
    if (b->ndim != ndim || b->shape[0] != rows || (ndim == 2 && b->shape[1] != cols)) {
        if (ndim == 1)
            PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd,)", name, rows);
        else
            PyErr_Format(PyExc_ValueError, "%s: expected shape (%zd, %zd)", name, rows, cols);
        return -1;
    }
    out->p = (double *)b->buf;
    out->rows = rows;
    out->cols = ndim == 2 ? cols : 1;
    if (b->strides[0] % 8 != 0 || (ndim == 2 && b->strides[1] % 8 != 0)) {
        PyErr_Format(PyExc_ValueError, "%s: unaligned strides", name);
        return -1;
    }
    out->rs = b->strides[0] / 8;
    out->cs = ndim == 2 ? b->strides[1] / 8 : 1;
    /* outputs: unit stride along the last axis (rows may be strided, e.g. views) */
    if (writable && !((ndim == 1 && out->rs == 1) || (ndim == 2 && out->cs == 1))) {
        PyErr_Format(PyExc_ValueError, "%s: expected unit stride along the last axis", name);
        return -1;
    }
    return 0;
}

/* The shape of a 2-D buffer (an array's row count before its other checks): 0, or -1
 * (no error set) when obj is no 2-D buffer. */
static int shape2(PyObject *obj, Py_ssize_t *rows, Py_ssize_t *cols) {
    Py_buffer probe;
    if (PyObject_GetBuffer(obj, &probe, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        return -1;
    }
    const int ok = probe.ndim == 2;
    if (ok) {
        *rows = probe.shape[0];
        *cols = probe.shape[1];
    }
    PyBuffer_Release(&probe);
    return ok ? 0 : -1;
}

#define AT(m, i, j) ((m).p[(i) * (m).rs + (j) * (m).cs])
#define V(m, i) ((m).p[(i) * (m).rs])

static int get_int(PyObject *obj, const char *name, long *out) {
    long value = PyLong_AsLong(obj);
    if (value == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: expected an int", name);
        return -1;
    }
    *out = value;
    return 0;
}

static int get_double(PyObject *obj, const char *name, double *out) {
    double value = PyFloat_AsDouble(obj);
    if (value == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: expected a float", name);
        return -1;
    }
    *out = value;
    return 0;
}

/* Constructors take keyword arguments only: two same-shaped arrays cannot be swapped. */
static int keywords_only(PyObject *args, const char *type) {
    if (PyTuple_GET_SIZE(args) != 0) {
        PyErr_Format(PyExc_TypeError, "%s() takes keyword arguments only (%zd positional given)",
                     type, PyTuple_GET_SIZE(args));
        return -1;
    }
    return 0;
}

/* The joint count of a model: 1 .. MAX_N. */
static int check_joints(long joints, const char *name) {
    if (joints < 1 || joints > MAX_N) {
        PyErr_Format(PyExc_ValueError, "%s: expected 1 to %d joints, got %ld", name, MAX_N, joints);
        return -1;
    }
    return 0;
}

/* ---- 3x3 algebra (row-major double[9]) ------------------------------------------ */
static void mm(const double *a, const double *b, double *c) { /* c = a b */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}
static void mm_bt(const double *a, const double *b, double *c) { /* c = a b^T */
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            c[3 * i + j] = a[3 * i] * b[3 * j] + a[3 * i + 1] * b[3 * j + 1] + a[3 * i + 2] * b[3 * j + 2];
}
static void mv(const double *a, const double *v, double *out) { /* out = a v */
    for (int i = 0; i < 3; i++) out[i] = a[3 * i] * v[0] + a[3 * i + 1] * v[1] + a[3 * i + 2] * v[2];
}
static void mv_t(const double *a, const double *v, double *out) { /* out = a^T v */
    for (int i = 0; i < 3; i++) out[i] = a[i] * v[0] + a[3 + i] * v[1] + a[6 + i] * v[2];
}

#define SMALL_ANGLE 1e-2
#define NEAR_PI 1e-3

/* log3 and Jlog3 (pinocchio's), as qpdual.control.so3.log3_jlog3; returns 0, or 1 near
 * pi where the caller falls back to the Python path (pinocchio's robust branch). */
static int log3_jlog3(const double *R, double *w, double *jlog) {
    double cos_ = 0.5 * (R[0] + R[4] + R[8] - 1.0);
    if (cos_ < -1.0 + 0.5 * NEAR_PI * NEAR_PI) return 1;
    double vx = R[7] - R[5], vy = R[2] - R[6], vz = R[3] - R[1];
    double theta = acos(cos_ < 1.0 ? cos_ : 1.0);
    double half_over_sinc, c;
    if (theta < SMALL_ANGLE) {
        double t2 = theta * theta;
        half_over_sinc = 0.5 + t2 * (1.0 / 12.0 + t2 * (7.0 / 720.0));
        c = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0));
    } else {
        double s = sin(theta);
        half_over_sinc = 0.5 * theta / s;
        c = 1.0 / (theta * theta) - (1.0 + cos_) / (2.0 * theta * s);
    }
    double wx = half_over_sinc * vx, wy = half_over_sinc * vy, wz = half_over_sinc * vz;
    double n2 = wx * wx + wy * wy + wz * wz;
    w[0] = wx; w[1] = wy; w[2] = wz;
    jlog[0] = 1.0 + c * (wx * wx - n2); jlog[1] = -0.5 * wz + c * wx * wy; jlog[2] = 0.5 * wy + c * wx * wz;
    jlog[3] = 0.5 * wz + c * wy * wx; jlog[4] = 1.0 + c * (wy * wy - n2); jlog[5] = -0.5 * wx + c * wy * wz;
    jlog[6] = -0.5 * wy + c * wz * wx; jlog[7] = 0.5 * wx + c * wz * wy; jlog[8] = 1.0 + c * (wz * wz - n2);
    return 0;
}

/* ---- compose ------------------------------------------------------------------------- */
/* ---- data layouts ---------------------------------------------------------------------
 * The flat float64 vectors Python fills for the kernels. Each is defined once, here: the
 * enums are what the C code indexes with, and the tables below (exported as
 * _kernels.LAYOUTS, {layout: {field: (offset, size)}}, size an int or the name of the
 * field holding it) are what qpdual.kernels.pack builds the vectors from. */
typedef struct { const char *name; int offset, size; const char *size_of; } LayoutField;

/* consts (C_REST + n,), written once by PinocchioQPBackend: n controlled joints, first
 * controlled joint, r (0 or 6 relative-task rows), m_lin linear rows; hand weights wp,
 * wo, hand gain, max feedback speed, chain gain, relative weights rwp, rwo, chain position
 * and rotation scales (soft), posture factor (rhs = factor (q - rest)), diag
 * (sqrt(w_posture + damping)), closed-chain basis (3x3 row-major), rest posture (n). */
enum { C_N, C_OFFSET, C_R, C_MLIN, C_WP, C_WO, C_GAIN, C_VMAX, C_CG, C_RWP, C_RWO,
       C_SCALE, C_POSTURE, C_DIAG, C_BASIS, C_SCALE_ROT = C_BASIS + 9, C_REST };
static const LayoutField consts_layout[] = {
    {"n", C_N, 1, NULL}, {"first", C_OFFSET, 1, NULL}, {"relative_rows", C_R, 1, NULL},
    {"linear_rows", C_MLIN, 1, NULL}, {"hand_position_weight", C_WP, 1, NULL},
    {"hand_orientation_weight", C_WO, 1, NULL}, {"hand_gain", C_GAIN, 1, NULL},
    {"max_feedback_speed", C_VMAX, 1, NULL}, {"chain_gain", C_CG, 1, NULL},
    {"relative_position_weight", C_RWP, 1, NULL}, {"relative_orientation_weight", C_RWO, 1, NULL},
    {"chain_position_scale", C_SCALE, 1, NULL}, {"posture_factor", C_POSTURE, 1, NULL},
    {"diagonal", C_DIAG, 1, NULL}, {"chain_basis", C_BASIS, 9, NULL},
    {"chain_rotation_scale", C_SCALE_ROT, 1, NULL}, {"rest", C_REST, 0, "n"}, {NULL, 0, 0, NULL}};

/* refs (54,): left p(3) R(9) v(6), right p R v, relative p R v (HandReferences.data). */
enum { R_LEFT = 0, R_RIGHT = 18, R_REL = 36, R_P = 0, R_R = 3, R_V = 12, R_SIZE = 54 };
static const LayoutField references_layout[] = {
    {"left_position", R_LEFT + R_P, 3, NULL}, {"left_rotation", R_LEFT + R_R, 9, NULL},
    {"left_velocity", R_LEFT + R_V, 6, NULL}, {"right_position", R_RIGHT + R_P, 3, NULL},
    {"right_rotation", R_RIGHT + R_R, 9, NULL}, {"right_velocity", R_RIGHT + R_V, 6, NULL},
    {"relative_position", R_REL + R_P, 3, NULL}, {"relative_rotation", R_REL + R_R, 9, NULL},
    {"relative_velocity", R_REL + R_V, 6, NULL}, {NULL, 0, 0, NULL}};

/* grasp (30,) of references(): offsets r_L, r_R (object frame), hand rotations in the
 * object frame (row-major), grasp axis (object frame), 3 unused. */
enum { G_LEFT_OFFSET = 0, G_RIGHT_OFFSET = 3, G_LEFT_ROT = 6, G_RIGHT_ROT = 15, G_AXIS = 24,
       G_UNUSED = 27, G_SIZE = 30 };
static const LayoutField grasp_layout[] = {
    {"left_offset", G_LEFT_OFFSET, 3, NULL}, {"right_offset", G_RIGHT_OFFSET, 3, NULL},
    {"left_rotation", G_LEFT_ROT, 9, NULL}, {"right_rotation", G_RIGHT_ROT, 9, NULL},
    {"axis", G_AXIS, 3, NULL}, {"unused", G_UNUSED, 3, NULL}, {NULL, 0, 0, NULL}};

/* parcel (P_SIZE = 17,) of Clearance: present (0/1), half sizes (3), pose in the hand frame
 * (R row-major 9, t 3), bounding radius. */
enum { P_PRESENT = 0, P_HALF = 1, P_ROT = 4, P_T = 13, P_BOUND = 16, P_SIZE = 17 };
static const LayoutField parcel_layout[] = {
    {"present", P_PRESENT, 1, NULL}, {"half", P_HALF, 3, NULL}, {"rotation", P_ROT, 9, NULL},
    {"translation", P_T, 3, NULL}, {"bound", P_BOUND, 1, NULL}, {NULL, 0, 0, NULL}};

/* consts (4,) of placo_targets: dt, hand gain, max feedback speed, closed-chain gain. */
enum { PL_DT, PL_GAIN, PL_VMAX, PL_CG, PL_SIZE };
static const LayoutField placo_layout[] = {
    {"dt", PL_DT, 1, NULL}, {"hand_gain", PL_GAIN, 1, NULL},
    {"max_feedback_speed", PL_VMAX, 1, NULL}, {"chain_gain", PL_CG, 1, NULL}, {NULL, 0, 0, NULL}};

/* joint table (joints, J_SIZE) of Clearance and SelfCollision: per joint 1..joints its
 * constant placement in its parent (R row-major, t), its parent joint (0 = root; parents
 * come first) and its unit axis in its own frame (a revolute joint). */
enum { J_ROT = 0, J_T = 9, J_PARENT = 12, J_AXIS = 13, J_SIZE = 16 };
static const LayoutField joint_layout[] = {
    {"rotation", J_ROT, 9, NULL}, {"translation", J_T, 3, NULL}, {"parent", J_PARENT, 1, NULL},
    {"axis", J_AXIS, 3, NULL}, {NULL, 0, 0, NULL}};

/* frame table (2, F_SIZE) of the Composer's own kinematics: per hand frame its constant
 * placement in its parent joint (R row-major, t) and that joint (1 .. joints; 0 = root). */
enum { F_ROT = 0, F_T = 9, F_JOINT = 12, F_SIZE = 13 };
static const LayoutField frame_layout[] = {
    {"rotation", F_ROT, 9, NULL}, {"translation", F_T, 3, NULL}, {"joint", F_JOINT, 1, NULL},
    {NULL, 0, 0, NULL}};

/* The composition of one tick (the readable twin: qpdual.control.qp.build_qp over the task objects): returns 0, or 1
 * near pi (nothing of rows/rhs/H/c/norms written yet; the caller falls back). */
static int compose_core(const double *c, int n, int off, int r, int m_lin, const double *qa,
                        Mat JL, Mat JR, Mat TL, Mat TR, Mat refs, long mode, Mat rows, Mat rhs,
                        Mat H, Mat grad, Mat eqb, Mat norms) {
    const int kb = 18 + r;
    {
        const double wp = c[C_WP], wo = c[C_WO], gain = c[C_GAIN], vmax = c[C_VMAX];
        double ref[R_SIZE];
        for (int i = 0; i < R_SIZE; i++) ref[i] = V(refs, i);
        double RL[9], RR[9], pL[3], pR[3];
        for (int i = 0; i < 3; i++) {
            for (int j = 0; j < 3; j++) {
                RL[3 * i + j] = AT(TL, i, j);
                RR[3 * i + j] = AT(TR, i, j);
            }
            pL[i] = AT(TL, i, 3);
            pR[i] = AT(TR, i, 3);
        }
        double B[MAX_KB][12];
        memset(B, 0, sizeof(B));
        double brhs[MAX_KB];
        double out_norms[6];
        /* hand tasks: rows 6..11 (left), 12..17 (right) */
        for (int h = 0; h < 2; h++) {
            const double *p = h ? pR : pL, *R = h ? RR : RL;
            const double *pd = ref + (h ? R_RIGHT : R_LEFT) + R_P;
            const double *Rd = ref + (h ? R_RIGHT : R_LEFT) + R_R;
            const double *vd = ref + (h ? R_RIGHT : R_LEFT) + R_V;
            double E[9], w[3], jlog[9], M[9], wd[3];
            mm_bt(R, Rd, E);
            if (log3_jlog3(E, w, jlog)) return 1;
            mm_bt(jlog, E, M);
            const int row = 6 + 6 * h, col = 6 * h;
            for (int i = 0; i < 3; i++) {
                B[row + i][col + i] = wp;
                for (int j = 0; j < 3; j++) B[row + 3 + i][col + 3 + j] = wo * M[3 * i + j];
            }
            double ex = p[0] - pd[0], ey = p[1] - pd[1], ez = p[2] - pd[2];
            double norm = sqrt(ex * ex + ey * ey + ez * ez);
            double g = gain * norm <= vmax ? gain : vmax / norm;
            mv(jlog, vd + 3, wd);
            brhs[row + 0] = wp * (g * ex - vd[0]);
            brhs[row + 1] = wp * (g * ey - vd[1]);
            brhs[row + 2] = wp * (g * ez - vd[2]);
            for (int i = 0; i < 3; i++) brhs[row + 3 + i] = wo * (g * w[i] - wd[i]);
            out_norms[2 * h] = norm;
            out_norms[2 * h + 1] = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        }
        /* relative task (right in left) and the closed chain: rows 0..5 (and 18..23) */
        double d[3] = {pR[0] - pL[0], pR[1] - pL[1], pR[2] - pL[2]};
        double RaT[9], RaTRR[9], E[9], w[3], jlog[9], local[3], ep[3], wd[3], rate[6];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) RaT[3 * i + j] = RL[3 * j + i];
        mm(RaT, RR, RaTRR);
        mm_bt(RaTRR, ref + R_REL + R_R, E);
        if (log3_jlog3(E, w, jlog)) return 1;
        mv(RaT, d, local);
        const double *tp = ref + R_REL + R_P, *tv = ref + R_REL + R_V;
        for (int i = 0; i < 3; i++) ep[i] = local[i] - tp[i];
        out_norms[4] = sqrt(ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2]);
        out_norms[5] = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        const double cg = c[C_CG];
        mv(jlog, tv + 3, wd);
        for (int i = 0; i < 3; i++) {
            rate[i] = tv[i] - cg * ep[i];
            rate[3 + i] = wd[i] - cg * w[i];
        }
        double Sd[9] = {0.0, -d[2], d[1], d[2], 0.0, -d[0], -d[1], d[0], 0.0};
        double JE[9], Mr[9], P[9], PS[9], chain_p[3];
        mm_bt(jlog, E, JE);
        mm(JE, RaT, Mr);
        mm(c + C_BASIS, RaT, P);
        mm(P, Sd, PS);
        mv(c + C_BASIS, rate, chain_p);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                B[i][j] = -P[3 * i + j];
                B[i][3 + j] = PS[3 * i + j];
                B[i][6 + j] = P[3 * i + j];
                B[3 + i][3 + j] = -Mr[3 * i + j];
                B[3 + i][9 + j] = Mr[3 * i + j];
            }
        double chain_rhs[6] = {chain_p[0], chain_p[1], chain_p[2], rate[3], rate[4], rate[5]};
        for (int i = 0; i < 6; i++) brhs[i] = -chain_rhs[i];
        if (r) {
            const double rwp = c[C_RWP], rwo = c[C_RWO];
            double RS[9];
            mm(RaT, Sd, RS);
            for (int i = 0; i < 3; i++) {
                for (int j = 0; j < 3; j++) {
                    B[18 + i][j] = -rwp * RaT[3 * i + j];
                    B[18 + i][3 + j] = rwp * RS[3 * i + j];
                    B[18 + i][6 + j] = rwp * RaT[3 * i + j];
                    B[21 + i][3 + j] = -rwo * Mr[3 * i + j];
                    B[21 + i][9 + j] = rwo * Mr[3 * i + j];
                }
                brhs[18 + i] = -rwp * rate[i];
                brhs[21 + i] = -rwo * rate[3 + i];
            }
        }
        /* rows m_lin .. m_lin+kb: B J over the controlled columns */
        /* J = [J_L; J_R] over the controlled columns, contiguous rows; then each row of
         * B J as a sum of the J rows B's nonzero entries pick (B is block-sparse). */
        double J[12][MAX_N];
        for (int k = 0; k < 6; k++)
            for (int j = 0; j < n; j++) {
                J[k][j] = AT(JL, k, off + j);
                J[6 + k][j] = AT(JR, k, off + j);
            }
        for (int i = 0; i < kb; i++) {
            double *out = rows.p + (Py_ssize_t)(m_lin + i) * rows.rs;
            double acc[MAX_N] = {0.0};
            for (int k = 0; k < 12; k++) {
                const double b = B[i][k];
                if (b == 0.0) continue;
                for (int j = 0; j < n; j++) acc[j] += b * J[k][j];
            }
            for (int j = 0; j < n; j++) out[j] = acc[j];
            rhs.p[m_lin + i] = brhs[i];
        }
        const double diag = c[C_DIAG], posture = c[C_POSTURE];
        double *rhs_posture = rhs.p + m_lin + kb;
        for (int j = 0; j < n; j++) rhs_posture[j] = (qa[j] - c[C_REST + j]) * posture;
        int first = 6; /* first task row of A within the kb block */
        if (mode == 1) {
            for (int i = 0; i < 6; i++) {
                const double scale = i < 3 ? c[C_SCALE] : c[C_SCALE_ROT];
                double *out = rows.p + (Py_ssize_t)(m_lin + i) * rows.rs;
                for (int j = 0; j < n; j++) out[j] *= scale;
                rhs.p[m_lin + i] *= scale;
            }
            first = 0;
        }
        if (mode == 0)
            for (int i = 0; i < 6; i++) AT(eqb, 0, i) = AT(eqb, 1, i) = chain_rhs[i];
        /* H = A^T A, c = b A over the task rows, plus the diagonal rows diag * I */
        for (int i = 0; i < n; i++) {
            for (int j = i; j < n; j++) H.p[i * H.rs + j] = 0.0;
            grad.p[i] = 0.0;
        }
        for (int k = first; k < kb; k++) {
            const double *a = rows.p + (Py_ssize_t)(m_lin + k) * rows.rs;
            const double bk = rhs.p[m_lin + k];
            for (int i = 0; i < n; i++) {
                const double ai = a[i];
                if (ai == 0.0) continue;
                double *Hi = H.p + i * H.rs;
                for (int j = i; j < n; j++) Hi[j] += ai * a[j];
                grad.p[i] += bk * ai;
            }
        }
        for (int i = 0; i < n; i++) {
            H.p[i * H.rs + i] += diag * diag;
            grad.p[i] += rhs_posture[i] * diag;
            for (int j = 0; j < i; j++) H.p[i * H.rs + j] = H.p[j * H.rs + i];
        }
        for (int i = 0; i < 6; i++) V(norms, i) = out_norms[i];
    }
    return 0;
}

/* stacked limits (StackedLimits.compute): D = max(sigma (b - M q), 0);
 * bound = sigma min(D / dt, speed, sqrt(2 a D)). */
static void limits_core(Mat M, Mat lo, Mat up, Mat speed, double inv_dt, double two_braking,
                        const double *q, double *out_lo, double *out_up) {
    const int braking = isfinite(two_braking);
    for (Py_ssize_t i = 0; i < M.rows; i++) {
        double value = 0.0;
        for (Py_ssize_t j = 0; j < M.cols; j++) value += AT(M, i, j) * q[j];
        double below = -V(lo, i) + value, above = V(up, i) - value;
        double s = V(speed, i);
        below = below > 0.0 ? below : 0.0;
        above = above > 0.0 ? above : 0.0;
        double fb = below * inv_dt, fa = above * inv_dt;
        fb = fb < s ? fb : s;
        fa = fa < s ? fa : s;
        if (braking) {
            double sb = sqrt(below * two_braking), sa = sqrt(above * two_braking);
            fb = fb < sb ? fb : sb;
            fa = fa < sa ? fa : sa;
        }
        out_lo[i] = -fb;
        out_up[i] = fa;
    }
}

/* Composer: the backend's buffers held for its lifetime, so that a tick passes only
 * what changes (q, the kinematics, the references). */
enum { W_CONSTS, W_ROWS, W_RHS, W_H, W_GRAD, W_EQB, W_NORMS, W_QA, W_TLO, W_TUP, W_LM,
       W_LLO, W_LUP, W_LSPEED, W_BLO, W_BUP, W_COUNT };
static const char *composer_names[W_COUNT] = {
    "consts", "rows", "rhs", "hessian", "gradient", "equality_bounds", "norms", "q_active",
    "true_lower", "true_upper", "limits_matrix", "limits_lower", "limits_upper",
    "limits_speed", "bounds_lower", "bounds_upper"};
/* The Composer's own hand kinematics (optional): the joint table, the frame table and the
 * outputs T_left, T_right (4, 4), J_left, J_right (6, joints). */
enum { K_JOINTS, K_FRAMES, K_TL, K_TR, K_JL, K_JR, K_COUNT };
static const char *kinematics_names[K_COUNT] = {
    "joint_table", "hand_frames", "pose_left", "pose_right", "jacobian_left", "jacobian_right"};

typedef struct {
    PyObject_HEAD
    Views views;
    Mat m[W_COUNT];
    double inv_dt, two_braking;
    int n, off, r, m_lin, m_limits, joints;
    /* own kinematics: k valid when `kinematics`; ancestor[h][j]: joint j + 1 moves hand h */
    int kinematics;
    Mat k[K_COUNT];
    unsigned char ancestor[2][MAX_N];
} Composer;

/* (the kinematics section, below) */
static int check_joint_table(Mat table, const char *name);
static void hand_kinematics(Mat table, Mat q, Mat frames, const unsigned char ancestor[][MAX_N],
                            Mat TL, Mat TR, Mat JL, Mat JR);

static void Composer_dealloc(Composer *self) {
    release_views(&self->views);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Composer_init(Composer *self, PyObject *args, PyObject *kwds) {
    /* Composer(*, consts, rows, rhs, hessian, gradient, equality_bounds, norms, q_active,
     *          true_lower, true_upper, limits_matrix, limits_lower, limits_upper,
     *          limits_speed, bounds_lower, bounds_upper, inv_dt, two_braking, joints,
     *          [joint_table, hand_frames, pose_left, pose_right, jacobian_left,
     *          jacobian_right])
     * joints: the model's joint count (q and the Jacobians' columns); the consts' n
     * controlled joints are joints first .. first + n - 1. The six optional arrays (all or
     * none) give compose_at its own kinematics: the joint table (joints, J_SIZE) of the
     * model (LAYOUTS["joint"]), the hand frames (2, F_SIZE) (LAYOUTS["frame"], left then
     * right) and the outputs, hand poses (4, 4) and LOCAL_WORLD_ALIGNED Jacobians
     * (6, joints). */
    static char *kwlist[] = {"consts", "rows", "rhs", "hessian", "gradient", "equality_bounds",
                             "norms", "q_active", "true_lower", "true_upper", "limits_matrix",
                             "limits_lower", "limits_upper", "limits_speed", "bounds_lower",
                             "bounds_upper", "inv_dt", "two_braking", "joints", "joint_table",
                             "hand_frames", "pose_left", "pose_right", "jacobian_left",
                             "jacobian_right", NULL};
    PyObject *o[W_COUNT];
    PyObject *ko[K_COUNT] = {NULL};
    double inv_dt, two_braking;
    int joints;
    release_views(&self->views);
    self->kinematics = 0;
    if (keywords_only(args, "Composer") ||
        !PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOOOOOOOOOOddi|OOOOOO", kwlist, &o[0],
                                     &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8],
                                     &o[9], &o[10], &o[11], &o[12], &o[13], &o[14], &o[15],
                                     &inv_dt, &two_braking, &joints, &ko[0], &ko[1], &ko[2],
                                     &ko[3], &ko[4], &ko[5]) ||
        check_joints(joints, "joints"))
        return -1;
    int given = 0;
    for (int k = 0; k < K_COUNT; k++) given += ko[k] != NULL && ko[k] != Py_None;
    if (given != 0 && given != K_COUNT) {
        PyErr_SetString(PyExc_ValueError, "Composer: joint_table, hand_frames, pose_left, "
                        "pose_right, jacobian_left and jacobian_right: give all or none");
        return -1;
    }
    Views *v = &self->views;
    Py_buffer *b = &v->views[0];
    if (PyObject_GetBuffer(o[0], b, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_ValueError, "consts: expected a float64 array");
        return -1;
    }
    v->count = 1;
    if (b->ndim != 1 || b->itemsize != 8 || strcmp(b->format, "d") != 0 || b->strides[0] != 8 ||
        b->shape[0] < C_REST) {
        PyErr_SetString(PyExc_ValueError, "consts: expected a contiguous float64 vector");
        goto fail;
    }
    const double *c = (const double *)b->buf;
    const int n = (int)c[C_N], off = (int)c[C_OFFSET], r = (int)c[C_R], m_lin = (int)c[C_MLIN];
    if (n < 1 || n > joints || off < 0 || off + n > joints || (r != 0 && r != 6) || m_lin < 0 ||
        b->shape[0] != C_REST + n) {
        PyErr_Format(PyExc_ValueError, "consts: inconsistent layout (n %d, first %d, relative "
                     "rows %d, linear rows %d, size %zd, for %d joints)", n, off, r, m_lin,
                     b->shape[0], joints);
        goto fail;
    }
    self->m[W_CONSTS].p = (double *)b->buf;
    const int total = m_lin + 18 + r + n;
    /* the limits matrix decides m_limits */
    Py_ssize_t m_limits, limits_cols;
    if (shape2(o[W_LM], &m_limits, &limits_cols)) {
        PyErr_SetString(PyExc_ValueError, "limits_matrix: expected a 2-D float64 array");
        goto fail;
    }
    const Py_ssize_t shapes[W_COUNT][2] = {
        {0, 0}, {total, n}, {total, -1}, {n, n}, {n, -1}, {2, 6}, {6, -1}, {n, -1},
        {n, -1}, {n, -1}, {m_limits, n}, {m_limits, -1}, {m_limits, -1}, {m_limits, -1},
        {m_limits, -1}, {m_limits, -1}};
    const int writable[W_COUNT] = {0, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1};
    for (int k = 1; k < W_COUNT; k++)
        if (get_array(v, o[k], composer_names[k], shapes[k][0], shapes[k][1], writable[k],
                      &self->m[k]))
            goto fail;
    if (given) {
        const Py_ssize_t kshapes[K_COUNT][2] = {
            {joints, J_SIZE}, {2, F_SIZE}, {4, 4}, {4, 4}, {6, joints}, {6, joints}};
        for (int k = 0; k < K_COUNT; k++)
            if (get_array(v, ko[k], kinematics_names[k], kshapes[k][0], kshapes[k][1], k >= K_TL,
                          &self->k[k]))
                goto fail;
        if (check_joint_table(self->k[K_JOINTS], "joint_table")) goto fail;
        memset(self->ancestor, 0, sizeof(self->ancestor));
        for (int h = 0; h < 2; h++) {
            const double joint = AT(self->k[K_FRAMES], h, F_JOINT);
            if (!(joint >= 0 && joint <= joints && joint == (double)(long)joint)) {
                PyErr_Format(PyExc_ValueError, "hand_frames: row %d: expected a joint 0 .. %d",
                             h, joints);
                goto fail;
            }
            for (int j = (int)joint; j > 0; j = (int)AT(self->k[K_JOINTS], j - 1, J_PARENT))
                self->ancestor[h][j - 1] = 1;
        }
        self->kinematics = 1;
    }
    self->inv_dt = inv_dt;
    self->two_braking = two_braking;
    self->n = n;
    self->off = off;
    self->r = r;
    self->m_lin = m_lin;
    self->m_limits = (int)m_limits;
    self->joints = joints;
    return 0;
fail:
    release_views(v);
    return -1;
}

/* One tick on the given kinematics: q projected into the true limits (q_active), the
 * stacked limits, then the composition. Py_True, or Py_False near pi (the composition is
 * left to Python). */
static PyObject *composer_tick(Composer *self, Mat q, Mat JL, Mat JR, Mat TL, Mat TR, Mat refs,
                               long mode) {
    if (mode < 0 || mode > 2) {
        PyErr_SetString(PyExc_ValueError, "mode: expected 0 (hard), 1 (soft) or 2 (off)");
        return NULL;
    }
    Mat *m = self->m;
    double *qa = m[W_QA].p;
    for (int j = 0; j < self->n; j++) {
        double x = V(q, self->off + j);
        x = x > V(m[W_TLO], j) ? x : V(m[W_TLO], j);
        x = x < V(m[W_TUP], j) ? x : V(m[W_TUP], j);
        qa[j] = x;
    }
    limits_core(m[W_LM], m[W_LLO], m[W_LUP], m[W_LSPEED], self->inv_dt, self->two_braking, qa,
                m[W_BLO].p, m[W_BUP].p);
    int near_pi = compose_core(m[W_CONSTS].p, self->n, self->off, self->r, self->m_lin, qa, JL,
                               JR, TL, TR, refs, mode, m[W_ROWS], m[W_RHS], m[W_H], m[W_GRAD],
                               m[W_EQB], m[W_NORMS]);
    PyObject *result = near_pi ? Py_False : Py_True;
    Py_INCREF(result);
    return result;
}

static PyObject *Composer_compose(Composer *self, PyObject *const *args, Py_ssize_t nargs) {
    /* compose(q (joints,), J_left (6, joints), J_right (6, joints), T_left (4, 4),
     *         T_right (4, 4), refs (54,), mode) -> bool
     * The tick on the caller's kinematics (composer_tick); False: near pi. */
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "compose: expected 7 arguments");
        return NULL;
    }
    if (self->views.count == 0) {
        PyErr_SetString(PyExc_RuntimeError, "Composer: not initialised");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat q, JL, JR, TL, TR, refs;
    long mode;
    const int joints = self->joints;
    if (get_array(&v, args[0], "q", joints, -1, 0, &q) ||
        get_array(&v, args[1], "J_left", 6, joints, 0, &JL) ||
        get_array(&v, args[2], "J_right", 6, joints, 0, &JR) ||
        get_array(&v, args[3], "T_left", 4, 4, 0, &TL) ||
        get_array(&v, args[4], "T_right", 4, 4, 0, &TR) ||
        get_array(&v, args[5], "refs", R_SIZE, -1, 0, &refs) ||
        get_int(args[6], "mode", &mode))
        goto done;
    result = composer_tick(self, q, JL, JR, TL, TR, refs, mode);
done:
    release_views(&v);
    return result;
}

static PyObject *Composer_compose_at(Composer *self, PyObject *const *args, Py_ssize_t nargs) {
    /* compose_at(q (joints,), refs (54,), mode) -> bool
     * The tick on the Composer's own kinematics: the hand poses and Jacobians at q into
     * pose_left, pose_right, jacobian_left, jacobian_right (hand_kinematics; written even
     * when False), then composer_tick on them; False: near pi. */
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "compose_at: expected 3 arguments");
        return NULL;
    }
    if (self->views.count == 0 || !self->kinematics) {
        PyErr_SetString(PyExc_RuntimeError, self->views.count == 0 ? "Composer: not initialised"
                        : "compose_at: the Composer was built without joint_table (no own "
                          "kinematics)");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat q, refs;
    long mode;
    if (get_array(&v, args[0], "q", self->joints, -1, 0, &q) ||
        get_array(&v, args[1], "refs", R_SIZE, -1, 0, &refs) ||
        get_int(args[2], "mode", &mode))
        goto done;
    {
        const Mat *k = self->k;
        hand_kinematics(k[K_JOINTS], q, k[K_FRAMES], (const unsigned char (*)[MAX_N])self->ancestor,
                        k[K_TL], k[K_TR], k[K_JL], k[K_JR]);
        result = composer_tick(self, q, k[K_JL], k[K_JR], k[K_TL], k[K_TR], refs, mode);
    }
done:
    release_views(&v);
    return result;
}

static PyMethodDef Composer_methods[] = {
    {"compose", (PyCFunction)(void (*)(void))Composer_compose, METH_FASTCALL,
     "compose(q, J_left, J_right, T_left, T_right, refs, mode) -> bool"},
    {"compose_at", (PyCFunction)(void (*)(void))Composer_compose_at, METH_FASTCALL,
     "compose_at(q, refs, mode) -> bool: compose on the Composer's own hand kinematics"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject ComposerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpdual._kernels.Composer",
    .tp_basicsize = sizeof(Composer),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The backend's QP buffers; compose() fills them for one tick.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Composer_init,
    .tp_dealloc = (destructor)Composer_dealloc,
    .tp_methods = Composer_methods,
};

/* ---- stacked limits ------------------------------------------------------------------ */
static PyObject *k_stacked_limits(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* stacked_limits(matrix (m, n), lower (m,), upper (m,), speed (m,), inv_dt,
     *                two_braking, q (n,), out_lower (m,), out_upper (m,)) -> None
     * D = max(sigma (b - M q), 0); bound = sigma min(D / dt, speed, sqrt(2 a D)). */
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "stacked_limits: expected 9 arguments");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat M, lo, up, speed, q, out_lo, out_up;
    double inv_dt, two_braking;
    Py_ssize_t m, n;
    if (shape2(args[0], &m, &n)) {
        PyErr_SetString(PyExc_ValueError, "matrix: expected a 2-D float64 array");
        return NULL;
    }
    if (get_array(&v, args[0], "matrix", m, n, 0, &M) ||
        get_array(&v, args[1], "lower", m, -1, 0, &lo) ||
        get_array(&v, args[2], "upper", m, -1, 0, &up) ||
        get_array(&v, args[3], "speed", m, -1, 0, &speed) ||
        get_double(args[4], "inv_dt", &inv_dt) ||
        get_double(args[5], "two_braking", &two_braking) ||
        get_array(&v, args[6], "q", n, -1, 0, &q) ||
        get_array(&v, args[7], "out_lower", m, -1, 1, &out_lo) ||
        get_array(&v, args[8], "out_upper", m, -1, 1, &out_up))
        goto done;
    {
        double qv[MAX_N];
        if (n > MAX_N) {
            PyErr_Format(PyExc_ValueError, "q: at most %d joints, got %zd", MAX_N, n);
            goto done;
        }
        for (Py_ssize_t j = 0; j < n; j++) qv[j] = V(q, j);
        limits_core(M, lo, up, speed, inv_dt, two_braking, qv, out_lo.p, out_up.p);
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    release_views(&v);
    return result;
}

/* ---- safety filter --------------------------------------------------------------------- */
#define ROW_TOLERANCE 1e-12

/* SafetyFilter: the controller's fixed arrays held for its lifetime.
 * SafetyFilter(*, true_lower, true_upper, limit_lower, limit_upper (joints,),
 *   box (2, >= joints + m) [lower; upper] of the joints then the m rows, matrix
 *   (m, joints), q_projected (joints,), dt, step, locked, joints)
 * locked: how many leading joints are locked (their command is 0 when the rows hold).
 * filter(q, previous, velocity, out_velocity, out_position) -> (limited, rows_ok):
 * a linear row still violated after clipping (by the solver's tolerance) is corrected
 * here as qpdual.control.qp.project_velocity does (its specification): the minimum-norm
 * step onto the violated rows, aimed ROW_TOLERANCE inside them, clipped into the box, up
 * to three times, then a scaling toward 0. rows_ok False: the kernel hands the tick
 * back to that Python function (violated rows it cannot meet all at once, whose least-
 * squares step lstsq takes; or non-finite values); out_velocity then holds the clipped
 * velocity (anti-jump and box) and out_position is not written. */
enum { F_TLO, F_TUP, F_LLO, F_LUP, F_BOX, F_C, F_QP, F_COUNT };

typedef struct {
    PyObject_HEAD
    Views views;
    Mat m[F_COUNT];
    double dt, step;
    int lock, rows, joints;
    double *work; /* rows x rows Gram matrix, then 3 x rows: right-hand side, y, pivots */
    int *violated;
} SafetyFilter;

static void SafetyFilter_dealloc(SafetyFilter *self) {
    release_views(&self->views);
    PyMem_Free(self->work);
    PyMem_Free(self->violated);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int SafetyFilter_init(SafetyFilter *self, PyObject *args, PyObject *kwds) {
    static char *kwlist[] = {"true_lower", "true_upper", "limit_lower", "limit_upper", "box",
                             "matrix", "q_projected", "dt", "step", "locked", "joints", NULL};
    PyObject *o[F_COUNT];
    double dt, step;
    int lock, joints;
    release_views(&self->views);
    if (keywords_only(args, "SafetyFilter") ||
        !PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOddii", kwlist, &o[F_TLO], &o[F_TUP],
                                     &o[F_LLO], &o[F_LUP], &o[F_BOX], &o[F_C], &o[F_QP], &dt,
                                     &step, &lock, &joints) ||
        check_joints(joints, "joints"))
        return -1;
    if (lock < 0 || lock > joints) {
        PyErr_Format(PyExc_ValueError, "locked: expected 0 to %d leading joints, got %d", joints, lock);
        return -1;
    }
    Views *v = &self->views;
    Py_ssize_t m, matrix_cols;
    if (shape2(o[F_C], &m, &matrix_cols)) {
        PyErr_SetString(PyExc_ValueError, "matrix: expected a 2-D float64 array");
        return -1;
    }
    if (get_array(v, o[F_TLO], "true_lower", joints, -1, 0, &self->m[F_TLO]) ||
        get_array(v, o[F_TUP], "true_upper", joints, -1, 0, &self->m[F_TUP]) ||
        get_array(v, o[F_LLO], "limit_lower", joints, -1, 0, &self->m[F_LLO]) ||
        get_array(v, o[F_LUP], "limit_upper", joints, -1, 0, &self->m[F_LUP]) ||
        get_array(v, o[F_C], "matrix", m, joints, 0, &self->m[F_C]) ||
        get_array(v, o[F_QP], "q_projected", joints, -1, 1, &self->m[F_QP]))
        goto fail;
    /* box: (2, k) with k >= joints + m, any strides */
    Py_buffer *bb = &v->views[v->count];
    if (PyObject_GetBuffer(o[F_BOX], bb, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_ValueError, "box: expected a float64 array");
        goto fail;
    }
    v->count++;
    if (bb->ndim != 2 || bb->shape[0] != 2 || bb->shape[1] < joints + m || bb->itemsize != 8 ||
        strcmp(bb->format, "d") != 0 || bb->strides[0] % 8 || bb->strides[1] % 8) {
        PyErr_Format(PyExc_ValueError, "box: expected a (2, >= %zd) float64 array", joints + m);
        goto fail;
    }
    self->m[F_BOX].p = (double *)bb->buf;
    self->m[F_BOX].rs = bb->strides[0] / 8;
    self->m[F_BOX].cs = bb->strides[1] / 8;
    self->dt = dt;
    self->step = step;
    self->lock = lock;
    self->rows = (int)m;
    self->joints = joints;
    PyMem_Free(self->work);
    PyMem_Free(self->violated);
    self->work = PyMem_Malloc(sizeof(double) * (size_t)(m * m + 3 * m + 1));
    self->violated = PyMem_Malloc(sizeof(int) * (size_t)(m + 1));
    if (self->work == NULL || self->violated == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    return 0;
fail:
    release_views(v);
    return -1;
}

/* Largest violation of lower <= C x <= upper over the m rows (box row k at joints + k). */
static double row_violation(const Mat C, const Mat box, int nj, int m, const double *x) {
    double worst = -INFINITY;
    for (int k = 0; k < m; k++) {
        double value = 0.0;
        for (int j = 0; j < nj; j++) value += AT(C, k, j) * x[j];
        const double below = AT(box, 0, nj + k) - value, above = value - AT(box, 1, nj + k);
        const double w = below > above ? below : above;
        if (!(w <= worst)) worst = w; /* NaN propagates as a violation */
    }
    return worst;
}

/* project_velocity's correction loop and scaling (qpdual.control.qp), on x (nj,) already
 * clipped into the box: up to three minimum-norm steps c = R^T y, (R R^T) y = t - R x
 * over the violated rows R (t just inside each violated side), each clipped into the box,
 * then x scaled toward 0 if a row is still violated. The Gram system is solved by a
 * Cholesky factorisation that skips rows dependent on earlier ones (pivot below 1e-13 of
 * the row's squared norm): for a consistent system this is its minimum-norm solution,
 * numpy.linalg.lstsq's; an inconsistent one (more violated rows than joints can meet)
 * is handed back. Returns 1 if the rows hold to ROW_TOLERANCE, 0 if handed back (x is
 * then changed: the caller keeps its own copy). */
static int project_rows(SafetyFilter *self, const Mat C, const Mat box, double *x) {
    const int nj = self->joints, m = self->rows;
    double *G = self->work, *r = G + (size_t)m * m, *y = r + m, *d = y + m;
    int *idx = self->violated;
    for (int pass = 0; pass < 3; pass++) {
        int k = 0;
        double worst = -INFINITY;
        for (int i = 0; i < m; i++) {
            double value = 0.0;
            for (int j = 0; j < nj; j++) value += AT(C, i, j) * x[j];
            const double lo = AT(box, 0, nj + i), hi = AT(box, 1, nj + i);
            const double below = lo - value, above = value - hi;
            const double w = below > above ? below : above;
            if (!(w <= worst)) worst = w;
            if (below > 0.0 || above > 0.0) {
                idx[k] = i;
                r[k] = (below > 0.0 ? lo + ROW_TOLERANCE : hi - ROW_TOLERANCE) - value;
                k++;
            }
        }
        if (worst <= ROW_TOLERANCE) return 1;
        if (!isfinite(worst)) return 0;
        for (int a = 0; a < k; a++)      /* G = R R^T (lower triangle) */
            for (int b = 0; b <= a; b++) {
                double sum = 0.0;
                for (int j = 0; j < nj; j++) sum += AT(C, idx[a], j) * AT(C, idx[b], j);
                G[a * m + b] = sum;
            }
        for (int a = 0; a < k; a++) {    /* G = L L^T, L in the lower triangle */
            const double norm2 = G[a * m + a];
            for (int b = 0; b <= a; b++) {
                if (b < a && d[b] == 0.0) {  /* skipped row: no column */
                    G[a * m + b] = 0.0;
                    continue;
                }
                double sum = G[a * m + b];
                for (int c = 0; c < b; c++) sum -= G[a * m + c] * G[b * m + c];
                if (b < a) {
                    G[a * m + b] = sum / G[b * m + b];
                } else if (sum > 1e-13 * norm2 && sum > 0.0) {
                    G[a * m + a] = sqrt(sum);
                    d[a] = 1.0;
                } else {
                    G[a * m + a] = 0.0;
                    d[a] = 0.0;
                }
            }
        }
        for (int a = 0; a < k; a++) {    /* L z = r */
            if (d[a] == 0.0) { y[a] = 0.0; continue; }
            double sum = r[a];
            for (int c = 0; c < a; c++) sum -= G[a * m + c] * y[c];
            y[a] = sum / G[a * m + a];
        }
        for (int a = k - 1; a >= 0; a--) { /* L^T y = z */
            if (d[a] == 0.0) { y[a] = 0.0; continue; }
            double sum = y[a];
            for (int c = a + 1; c < k; c++) sum -= G[c * m + a] * y[c];
            y[a] = sum / G[a * m + a];
        }
        double step[MAX_N];
        for (int j = 0; j < nj; j++) {
            double sum = 0.0;
            for (int a = 0; a < k; a++) sum += AT(C, idx[a], j) * y[a];
            step[j] = sum;
        }
        for (int a = 0; a < k; a++) { /* a skipped row must hold too, else lstsq's least */
            if (d[a] != 0.0) continue;  /* squares differ: hand the tick back */
            double value = 0.0;
            for (int j = 0; j < nj; j++) value += AT(C, idx[a], j) * step[j];
            if (!(fabs(value - r[a]) <= 1e-12 + 1e-9 * fabs(r[a]))) return 0;
        }
        for (int j = 0; j < nj; j++) {
            double xj = x[j] + step[j];
            const double lo_ = AT(box, 0, j), hi_ = AT(box, 1, j);
            xj = xj > lo_ ? xj : lo_;
            xj = xj < hi_ ? xj : hi_;
            x[j] = xj;
        }
    }
    if (row_violation(C, box, nj, m, x) <= ROW_TOLERANCE) return 1;
    double scale = 1.0;
    for (int i = 0; i < m; i++) {
        double value = 0.0;
        for (int j = 0; j < nj; j++) value += AT(C, i, j) * x[j];
        const double lo = AT(box, 0, nj + i), hi = AT(box, 1, nj + i);
        if (value > hi) { const double s_ = hi / value; if (s_ < scale) scale = s_; }
        if (value < lo) { const double s_ = lo / value; if (s_ < scale) scale = s_; }
    }
    if (!(scale > 0.0)) scale = 0.0;
    for (int j = 0; j < nj; j++) x[j] *= scale;
    return isfinite(scale) ? 1 : 0;
}

static PyObject *SafetyFilter_filter(SafetyFilter *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "filter: expected 5 arguments");
        return NULL;
    }
    if (self->views.count == 0) {
        PyErr_SetString(PyExc_RuntimeError, "SafetyFilter: not initialised");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat q, prev, vel, out_v, out_p;
    const int nj = self->joints;
    if (get_array(&v, args[0], "q", nj, -1, 0, &q) ||
        get_array(&v, args[1], "previous", nj, -1, 0, &prev) ||
        get_array(&v, args[2], "velocity", nj, -1, 0, &vel) ||
        get_array(&v, args[3], "out_velocity", nj, -1, 1, &out_v) ||
        get_array(&v, args[4], "out_position", nj, -1, 1, &out_p))
        goto done;
    {
        const Mat *m = self->m;
        const Mat box = m[F_BOX], C = m[F_C];
        const double step = self->step, dt = self->dt;
        double *qp = m[F_QP].p;
        double x[MAX_N];
        int limited = 0;
        for (int i = 0; i < nj; i++) {
            double qi = V(q, i);
            qi = qi > V(m[F_TLO], i) ? qi : V(m[F_TLO], i);
            qi = qi < V(m[F_TUP], i) ? qi : V(m[F_TUP], i);
            qp[i] = qi;
            if (fabs(V(vel, i) - V(prev, i)) > step) limited = 1;
        }
        for (int i = 0; i < nj; i++) {
            double xi = V(vel, i);
            if (limited) {
                double a = V(prev, i) - step, b = V(prev, i) + step;
                xi = xi > a ? xi : a;
                xi = xi < b ? xi : b;
            }
            double lo_ = AT(box, 0, i), hi_ = AT(box, 1, i);
            xi = xi > lo_ ? xi : lo_;
            xi = xi < hi_ ? xi : hi_;
            x[i] = xi;
        }
        int rows_ok = 1;
        if (self->rows && !(row_violation(C, box, nj, self->rows, x) <= ROW_TOLERANCE)) {
            double clipped[MAX_N];
            memcpy(clipped, x, sizeof(double) * (size_t)nj);
            rows_ok = project_rows(self, C, box, x);
            if (!rows_ok) memcpy(x, clipped, sizeof(double) * (size_t)nj);
        }
        if (rows_ok)
            for (int i = 0; i < self->lock; i++) x[i] = 0.0;
        for (int i = 0; i < nj; i++) out_v.p[i] = x[i];
        if (rows_ok) {
            for (int i = 0; i < nj; i++) {
                double p = qp[i] + dt * x[i];
                double lo_ = V(m[F_LLO], i) < qp[i] ? V(m[F_LLO], i) : qp[i];
                double hi_ = V(m[F_LUP], i) > qp[i] ? V(m[F_LUP], i) : qp[i];
                p = p > lo_ ? p : lo_;
                p = p < hi_ ? p : hi_;
                out_p.p[i] = p;
            }
        }
        result = PyTuple_Pack(2, limited ? Py_True : Py_False, rows_ok ? Py_True : Py_False);
    }
done:
    release_views(&v);
    return result;
}

static PyMethodDef SafetyFilter_methods[] = {
    {"filter", (PyCFunction)(void (*)(void))SafetyFilter_filter, METH_FASTCALL,
     "filter(q, previous, velocity, out_velocity, out_position) -> (limited, rows_ok)"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject SafetyFilterType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpdual._kernels.SafetyFilter",
    .tp_basicsize = sizeof(SafetyFilter),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The controller's limits; filter() makes one tick's command safe.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)SafetyFilter_init,
    .tp_dealloc = (destructor)SafetyFilter_dealloc,
    .tp_methods = SafetyFilter_methods,
};

/* ---- references ------------------------------------------------------------------------ */
static PyObject *k_references(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* references(grasp (30,), object_position (3,), object_rotation (3, 3), object_twist
     *   (6,), relative_twist (12,), out refs (54,), project, dt) -> None
     * grasp: left offset r_L (3), right offset r_R (3) in the object frame, left and
     * right hand rotations in the object frame (9 + 9, row-major), the grasp axis in the
     * object frame (3), 3 unused. relative_twist: sum_k w_k x_dot_{C,k}; with project,
     * its linear parts are projected on the grasp axis and its angular parts dropped (the
     * closed chain only lets the hands move along it); dt > 0 integrates it into the
     * offsets (in place, object frame). Then eq:merge:
     * x_dot_i = G_i^T x_dot_o + relative, i.e. v_i = v_o + w_o x r_i (+ relative), and the
     * relative target of HandReferences.update_relative. */
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "references: expected 8 arguments");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat grasp, po, Ro, tw, rel, out;
    double dt;
    int project = PyObject_IsTrue(args[6]);
    if (project < 0) return NULL;
    if (get_array(&v, args[0], "grasp", 30, -1, 1, &grasp) ||
        get_array(&v, args[1], "object_position", 3, -1, 0, &po) ||
        get_array(&v, args[2], "object_rotation", 3, 3, 0, &Ro) ||
        get_array(&v, args[3], "object_twist", 6, -1, 0, &tw) ||
        get_array(&v, args[4], "relative_twist", 12, -1, 0, &rel) ||
        get_array(&v, args[5], "refs", R_SIZE, -1, 1, &out) ||
        get_double(args[7], "dt", &dt))
        goto done;
    {
        double R[9], o[6], rv[12];
        double *g = grasp.p;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) R[3 * i + j] = AT(Ro, i, j);
        for (int i = 0; i < 6; i++) o[i] = V(tw, i);
        for (int i = 0; i < 12; i++) rv[i] = V(rel, i);
        if (project) {
            double axis[3];
            mv(R, g + 24, axis);
            for (int h = 0; h < 2; h++) {
                double *x = rv + 6 * h;
                const double along = axis[0] * x[0] + axis[1] * x[1] + axis[2] * x[2];
                for (int i = 0; i < 3; i++) {
                    x[i] = axis[i] * along;
                    x[3 + i] = 0.0;
                }
            }
        }
        if (dt > 0.0) {
            for (int h = 0; h < 2; h++) {
                double local[3];
                mv_t(R, rv + 6 * h, local);
                for (int i = 0; i < 3; i++) g[3 * h + i] += dt * local[i];
            }
        }
        double *ref = out.p;
        for (int h = 0; h < 2; h++) {
            double r[3];
            mv(R, g + 3 * h, r);
            double *base = ref + (h ? R_RIGHT : R_LEFT);
            for (int i = 0; i < 3; i++) base[R_P + i] = V(po, i) + r[i];
            mm(R, g + 6 + 9 * h, base + R_R);
            const double vx = o[0], vy = o[1], vz = o[2], wx = o[3], wy = o[4], wz = o[5];
            const double *rk = rv + 6 * h;
            base[R_V + 0] = (vx + wy * r[2] - wz * r[1]) + rk[0];
            base[R_V + 1] = (vy + wz * r[0] - wx * r[2]) + rk[1];
            base[R_V + 2] = (vz + wx * r[1] - wy * r[0]) + rk[2];
            base[R_V + 3] = wx + rk[3];
            base[R_V + 4] = wy + rk[4];
            base[R_V + 5] = wz + rk[5];
        }
        /* relative target: p = R_L^T d, R = R_L^T R_R, rate R_L^T (v_R - v_L - w_L x d),
         * R_L^T (w_R - w_L) */
        const double *RL = ref + R_LEFT + R_R, *RRr = ref + R_RIGHT + R_R;
        const double *vl = ref + R_LEFT + R_V, *vr = ref + R_RIGHT + R_V;
        double d[3], u[3], om[3];
        for (int i = 0; i < 3; i++) d[i] = ref[R_RIGHT + R_P + i] - ref[R_LEFT + R_P + i];
        mv_t(RL, d, ref + R_REL + R_P);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                ref[R_REL + R_R + 3 * i + j] = RL[i] * RRr[j] + RL[3 + i] * RRr[3 + j] + RL[6 + i] * RRr[6 + j];
        u[0] = vr[0] - vl[0] - (vl[4] * d[2] - vl[5] * d[1]);
        u[1] = vr[1] - vl[1] - (vl[5] * d[0] - vl[3] * d[2]);
        u[2] = vr[2] - vl[2] - (vl[3] * d[1] - vl[4] * d[0]);
        for (int i = 0; i < 3; i++) om[i] = vr[3 + i] - vl[3 + i];
        mv_t(RL, u, ref + R_REL + R_V);
        mv_t(RL, om, ref + R_REL + R_V + 3);
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    release_views(&v);
    return result;
}

/* ---- pose errors ------------------------------------------------------------------------ */
/* |log3(R)| = atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2): the rotation angle, robust
 * near 0 and near pi. */
static double rotation_angle(const double *R) {
    const double x = R[7] - R[5], y = R[2] - R[6], z = R[3] - R[1];
    return atan2(0.5 * sqrt(x * x + y * y + z * z), 0.5 * (R[0] + R[4] + R[8] - 1.0));
}

static PyObject *k_pose_errors(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* pose_errors(T_left (4, 4), T_right (4, 4), refs (54,), out (6,)) -> None: the norms of
     * the left, right (position m, rotation rad) and relative (right in left) errors. */
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "pose_errors: expected 4 arguments");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat TL, TR, refs, out;
    if (get_array(&v, args[0], "T_left", 4, 4, 0, &TL) ||
        get_array(&v, args[1], "T_right", 4, 4, 0, &TR) ||
        get_array(&v, args[2], "refs", R_SIZE, -1, 0, &refs) ||
        get_array(&v, args[3], "out", 6, -1, 1, &out))
        goto done;
    {
        double ref[R_SIZE], RL[9], RR[9], pL[3], pR[3], E[9];
        for (int i = 0; i < R_SIZE; i++) ref[i] = V(refs, i);
        for (int i = 0; i < 3; i++) {
            for (int j = 0; j < 3; j++) {
                RL[3 * i + j] = AT(TL, i, j);
                RR[3 * i + j] = AT(TR, i, j);
            }
            pL[i] = AT(TL, i, 3);
            pR[i] = AT(TR, i, 3);
        }
        for (int h = 0; h < 2; h++) {
            const double *p = h ? pR : pL, *base = ref + (h ? R_RIGHT : R_LEFT);
            double ex = p[0] - base[R_P], ey = p[1] - base[R_P + 1], ez = p[2] - base[R_P + 2];
            out.p[2 * h] = sqrt(ex * ex + ey * ey + ez * ez);
            mm_bt(h ? RR : RL, base + R_R, E);
            out.p[2 * h + 1] = rotation_angle(E);
        }
        double d[3] = {pR[0] - pL[0], pR[1] - pL[1], pR[2] - pL[2]}, local[3], rel[9];
        mv_t(RL, d, local);
        double ex = local[0] - ref[R_REL + R_P], ey = local[1] - ref[R_REL + R_P + 1],
               ez = local[2] - ref[R_REL + R_P + 2];
        out.p[4] = sqrt(ex * ex + ey * ey + ez * ez);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                rel[3 * i + j] = RL[i] * RR[j] + RL[3 + i] * RR[3 + j] + RL[6 + i] * RR[6 + j];
        mm_bt(rel, ref + R_REL + R_R, E);
        out.p[5] = rotation_angle(E);
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    release_views(&v);
    return result;
}

/* ---- PlaCo backend targets ------------------------------------------------------------ */
/* Rodrigues, as qpdual.control.so3.exp3 (series below SMALL_ANGLE). */
static void exp3(const double *w, double *R) {
    const double wx = w[0], wy = w[1], wz = w[2], t2 = wx * wx + wy * wy + wz * wz;
    double a, b;
    if (t2 < SMALL_ANGLE * SMALL_ANGLE) {
        a = 1.0 - t2 * (1.0 / 6.0 - t2 / 120.0);
        b = 0.5 - t2 * (1.0 / 24.0 - t2 / 720.0);
    } else {
        const double theta = sqrt(t2);
        a = sin(theta) / theta;
        b = (1.0 - cos(theta)) / t2;
    }
    R[0] = 1.0 + b * (wx * wx - t2); R[1] = -a * wz + b * wx * wy; R[2] = a * wy + b * wx * wz;
    R[3] = a * wz + b * wy * wx; R[4] = 1.0 + b * (wy * wy - t2); R[5] = -a * wx + b * wy * wz;
    R[6] = -a * wy + b * wz * wx; R[7] = a * wx + b * wz * wy; R[8] = 1.0 + b * (wz * wz - t2);
}

static PyObject *k_placo_targets(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* placo_targets(T_left (4, 4), T_right (4, 4), refs (54,), consts (4,), out (36,),
     * errors (6,)) -> bool: PlacoBackend._targets (its specification). consts: dt, hand
     * gain, max feedback speed, closed-chain gain. out: left, right, relative target
     * position (3) and rotation (9); errors: the status norms. False near pi: nothing
     * written, the caller runs the Python path. */
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "placo_targets: expected 6 arguments");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat TL, TR, refs, consts, out, errors;
    if (get_array(&v, args[0], "T_left", 4, 4, 0, &TL) ||
        get_array(&v, args[1], "T_right", 4, 4, 0, &TR) ||
        get_array(&v, args[2], "refs", R_SIZE, -1, 0, &refs) ||
        get_array(&v, args[3], "consts", 4, -1, 0, &consts) ||
        get_array(&v, args[4], "out", 36, -1, 1, &out) ||
        get_array(&v, args[5], "errors", 6, -1, 1, &errors))
        goto done;
    {
        const double dt = V(consts, 0), gain = V(consts, 1), vmax = V(consts, 2),
                     chain_gain = V(consts, 3);
        double ref[R_SIZE], R[3][9], p[3][3], target[36], norms[6];
        for (int i = 0; i < R_SIZE; i++) ref[i] = V(refs, i);
        for (int i = 0; i < 3; i++) {
            for (int j = 0; j < 3; j++) {
                R[0][3 * i + j] = AT(TL, i, j);
                R[1][3 * i + j] = AT(TR, i, j);
            }
            p[0][i] = AT(TL, i, 3);
            p[1][i] = AT(TR, i, 3);
        }
        double d[3] = {p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]};
        mv_t(R[0], d, p[2]);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                R[2][3 * i + j] = R[0][i] * R[1][j] + R[0][3 + i] * R[1][3 + j] +
                                  R[0][6 + i] * R[1][6 + j];
        for (int k = 0; k < 3; k++) {
            const double *base = ref + 18 * k;
            double e[3] = {p[k][0] - base[R_P], p[k][1] - base[R_P + 1], p[k][2] - base[R_P + 2]};
            const double norm = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
            const double g = k == 2 ? chain_gain : (gain * norm <= vmax ? gain : vmax / norm);
            double E[9], w[3], jlog[9], omega[3], step[3], S[9];
            mm_bt(R[k], base + R_R, E);
            if (log3_jlog3(E, w, jlog)) goto near_pi;
            mv(E, base + R_V + 3, omega);
            norms[2 * k] = norm;
            norms[2 * k + 1] = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
            for (int i = 0; i < 3; i++) {
                target[12 * k + i] = p[k][i] + dt * (base[R_V + i] - g * e[i]);
                step[i] = dt * (omega[i] - g * w[i]);
            }
            exp3(step, S);
            mm(S, R[k], target + 12 * k + 3);
        }
        for (int i = 0; i < 36; i++) out.p[i * out.rs] = target[i];
        for (int i = 0; i < 6; i++) errors.p[i * errors.rs] = norms[i];
        Py_INCREF(Py_True);
        result = Py_True;
        goto done;
    near_pi:
        Py_INCREF(Py_False);
        result = Py_False;
    }
done:
    release_views(&v);
    return result;
}

/* ---- skills: DMP step and obstacle coupling ------------------------------------------------ */
/* A list of n floats (the DMP's hot-path state). */
static int read_list(PyObject *list, const char *name, Py_ssize_t n, double *out) {
    if (!PyList_CheckExact(list) || PyList_GET_SIZE(list) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected a list of %zd floats", name, n);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PyList_GET_ITEM(list, i);
        double x = PyFloat_CheckExact(item) ? PyFloat_AS_DOUBLE(item) : PyFloat_AsDouble(item);
        if (x == -1.0 && PyErr_Occurred()) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "%s[%zd]: expected a float", name, i);
            return -1;
        }
        out[i] = x;
    }
    return 0;
}

static int write_list(PyObject *list, Py_ssize_t n, const double *values) {
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *x = PyFloat_FromDouble(values[i]);
        if (x == NULL) return -1;
        PyObject *old = PyList_GET_ITEM(list, i);
        PyList_SET_ITEM(list, i, x);
        Py_DECREF(old);
    }
    return 0;
}

#define DMP_MAX_DIMS 16

static PyObject *k_dmp_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* dmp_step(y, yd, ydd, g, g_target, y0, table, s, dt, tau, alpha, beta, alpha_k, alpha_g,
     *          steps_per_unit, s_max, coupling_acc, y_out, yd_out, ydd_out) -> s_next
     * One semi-implicit Euler tick of eq:dmp_1_c (DMP.step's arithmetic, same order): the
     * state lists are updated in place and mirrored into the float64 arrays *_out.
     * table: the flat forcing table (list) or None; coupling_acc: n floats or None. */
    if (nargs != 20) {
        PyErr_SetString(PyExc_TypeError, "dmp_step: expected 20 arguments");
        return NULL;
    }
    if (!PyList_CheckExact(args[0])) {
        PyErr_SetString(PyExc_ValueError, "y: expected a list of floats");
        return NULL;
    }
    const Py_ssize_t n = PyList_GET_SIZE(args[0]);
    if (n < 1 || n > DMP_MAX_DIMS) {
        PyErr_Format(PyExc_ValueError, "y: expected 1 to %d dimensions", DMP_MAX_DIMS);
        return NULL;
    }
    double y[DMP_MAX_DIMS], yd[DMP_MAX_DIMS], ydd[DMP_MAX_DIMS], g[DMP_MAX_DIMS],
        gt[DMP_MAX_DIMS], y0[DMP_MAX_DIMS], extra[DMP_MAX_DIMS];
    double s, dt, tau, alpha, beta, alpha_k, alpha_g, steps, s_max;
    if (read_list(args[0], "y", n, y) || read_list(args[1], "yd", n, yd) ||
        read_list(args[2], "ydd", n, ydd) || read_list(args[3], "g", n, g) ||
        read_list(args[4], "g_target", n, gt) || read_list(args[5], "y0", n, y0) ||
        get_double(args[7], "s", &s) || get_double(args[8], "dt", &dt) ||
        get_double(args[9], "tau", &tau) || get_double(args[10], "alpha", &alpha) ||
        get_double(args[11], "beta", &beta) || get_double(args[12], "alpha_k", &alpha_k) ||
        get_double(args[13], "alpha_g", &alpha_g) ||
        get_double(args[14], "steps_per_unit", &steps) || get_double(args[15], "s_max", &s_max))
        return NULL;
    const int coupled = args[16] != Py_None;
    if (coupled) {
        PyObject *seq = PySequence_Fast(args[16], "coupling_acc: expected a sequence of floats");
        if (seq == NULL) return NULL;
        if (PySequence_Fast_GET_SIZE(seq) != n) {
            Py_DECREF(seq);
            PyErr_Format(PyExc_ValueError, "coupling_acc: expected %zd values", n);
            return NULL;
        }
        for (Py_ssize_t j = 0; j < n; j++) {
            extra[j] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, j));
            if (extra[j] == -1.0 && PyErr_Occurred()) {
                Py_DECREF(seq);
                return NULL;
            }
        }
        Py_DECREF(seq);
    }
    /* the forcing table: 2 n entries around s */
    PyObject *table = args[6];
    const double k = exp(-alpha_k * s);
    const double pos = s * steps;
    const Py_ssize_t i = (Py_ssize_t)pos;
    int use_table = 0;
    double frac = 0.0;
    Py_ssize_t base = 0;
    if (table != Py_None) {
        if (!PyList_CheckExact(table)) {
            PyErr_SetString(PyExc_ValueError, "table: expected a list of floats or None");
            return NULL;
        }
        if (i < s_max * steps) {
            frac = pos - i;
            base = i * n;
            if (base + 2 * n > PyList_GET_SIZE(table)) {
                PyErr_SetString(PyExc_ValueError, "table: shorter than s_max * steps_per_unit");
                return NULL;
            }
            use_table = 1;
        }
    }
    const double inv_tau2 = 1.0 / (tau * tau), ab = alpha * beta;
    const double gain_g = 1.0 - exp(-alpha_g * dt / tau);
    for (Py_ssize_t j = 0; j < n; j++) {
        double f = 0.0;
        if (use_table) {
            double a = PyFloat_AsDouble(PyList_GET_ITEM(table, base + j));
            double b = PyFloat_AsDouble(PyList_GET_ITEM(table, base + n + j));
            f = a + (b - a) * frac;
        }
        double acc = (alpha * (beta * (g[j] - y[j]) - tau * yd[j]) - ab * (g[j] - y0[j]) * k + f) * inv_tau2;
        if (coupled) acc += extra[j];
        ydd[j] = acc;
        double v = yd[j] + acc * dt;
        yd[j] = v;
        y[j] += v * dt;
        g[j] += (gt[j] - g[j]) * gain_g;
    }
    if (PyErr_Occurred()) return NULL;
    if (write_list(args[0], n, y) || write_list(args[1], n, yd) || write_list(args[2], n, ydd) ||
        write_list(args[3], n, g))
        return NULL;
    Views v = {.count = 0};
    Mat oy, oyd, oydd;
    if (get_array(&v, args[17], "y_out", n, -1, 1, &oy) ||
        get_array(&v, args[18], "yd_out", n, -1, 1, &oyd) ||
        get_array(&v, args[19], "ydd_out", n, -1, 1, &oydd)) {
        release_views(&v);
        return NULL;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        oy.p[j] = y[j];
        oyd.p[j] = yd[j];
        oydd.p[j] = ydd[j];
    }
    release_views(&v);
    return PyFloat_FromDouble(s + dt / tau);
}

static PyObject *k_oa_coupling(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* oa_coupling(y, yd, obstacles (m, 3), active (m,) bool, gamma, beta, out) -> out
     * eq:oa_main in 3-D (ObstacleCoupling.coupling's arithmetic): y, yd sequences of 3
     * floats; out a list of 3 floats, overwritten. */
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "oa_coupling: expected 7 arguments");
        return NULL;
    }
    double y[3], yd[3], gamma, beta;
    for (int a = 0; a < 2; a++) {
        PyObject *seq = PySequence_Fast(args[a], a ? "yd: expected 3 floats" : "y: expected 3 floats");
        if (seq == NULL) return NULL;
        if (PySequence_Fast_GET_SIZE(seq) != 3) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, a ? "yd: expected 3 floats" : "y: expected 3 floats");
            return NULL;
        }
        for (int j = 0; j < 3; j++) (a ? yd : y)[j] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, j));
        Py_DECREF(seq);
        if (PyErr_Occurred()) return NULL;
    }
    if (get_double(args[4], "gamma", &gamma) || get_double(args[5], "beta", &beta)) return NULL;
    if (!PyList_CheckExact(args[6]) || PyList_GET_SIZE(args[6]) != 3) {
        PyErr_SetString(PyExc_ValueError, "out: expected a list of 3 floats");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Py_ssize_t m, obstacle_cols;
    Mat obstacles;
    if (shape2(args[2], &m, &obstacle_cols)) {
        PyErr_SetString(PyExc_ValueError, "obstacles: expected a float64 (m, 3) array");
        return NULL;
    }
    if (get_array(&v, args[2], "obstacles", m, 3, 0, &obstacles)) goto done;
    Py_buffer *ab = &v.views[v.count];
    if (PyObject_GetBuffer(args[3], ab, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        PyErr_SetString(PyExc_ValueError, "active: expected a bool array");
        goto done;
    }
    v.count++;
    if (ab->ndim != 1 || ab->shape[0] != m || ab->itemsize != 1 || strcmp(ab->format, "?") != 0) {
        PyErr_Format(PyExc_ValueError, "active: expected a bool array of shape (%zd,)", m);
        goto done;
    }
    {
        double c[3] = {0.0, 0.0, 0.0};
        const double vv = yd[0] * yd[0] + yd[1] * yd[1] + yd[2] * yd[2];
        if (vv > 1e-24) {
            const double speed = sqrt(vv);
            for (Py_ssize_t k = 0; k < m; k++) {
                if (!((const char *)ab->buf)[k * ab->strides[0]]) continue;
                const double a0 = AT(obstacles, k, 0) - y[0], a1 = AT(obstacles, k, 1) - y[1],
                             a2 = AT(obstacles, k, 2) - y[2];
                const double av = a0 * yd[0] + a1 * yd[1] + a2 * yd[2];
                const double r = av / vv;
                const double p0 = a0 - r * yd[0], p1 = a1 - r * yd[1], p2 = a2 - r * yd[2];
                const double pn = sqrt(p0 * p0 + p1 * p1 + p2 * p2);
                if (pn < 1e-12) continue;
                const double theta = atan2(pn * speed, av);
                const double gk = -gamma * theta * exp(-beta * theta) * speed / pn;
                c[0] += gk * p0;
                c[1] += gk * p1;
                c[2] += gk * p2;
            }
        }
        if (write_list(args[6], 3, c) == 0) {
            Py_INCREF(args[6]);
            result = args[6];
        }
    }
done:
    release_views(&v);
    return result;
}

/* ---- joint kinematics of Clearance and SelfCollision ----------------------------------- */
/* A joint table (joints, J_SIZE) checked: parents first, unit axes. */
static int check_joint_table(Mat table, const char *name) {
    for (Py_ssize_t j = 0; j < table.rows; j++) {
        const double parent = AT(table, j, J_PARENT);
        if (!(parent >= 0 && parent <= j && parent == (double)(long)parent)) {
            PyErr_Format(PyExc_ValueError, "%s: row %zd: expected a topologically ordered tree "
                         "(parent 0 .. %zd)", name, j, j);
            return -1;
        }
        const double ax = AT(table, j, J_AXIS), ay = AT(table, j, J_AXIS + 1),
                     az = AT(table, j, J_AXIS + 2);
        if (!(fabs(ax * ax + ay * ay + az * az - 1.0) < 1e-9)) {
            PyErr_Format(PyExc_ValueError, "%s: row %zd: expected a unit joint axis", name, j);
            return -1;
        }
    }
    return 0;
}

/* The joint frames at q: o_M_j = o_M_parent M_j Rot(a_j, q_j) (R row-major, origin t) and
 * the joints' axes in the root frame w_j = R_j a_j. Axes along x, y or z turn by their
 * exact cos/sin entries (the Rz arithmetic of the revolute-z kernels), others by
 * Rodrigues' formula. */
static void joint_frames(Mat table, Mat q, double R[][9], double t[][3], double w[][3]) {
    for (Py_ssize_t j = 0; j < table.rows; j++) {
        const int parent = (int)AT(table, j, J_PARENT) - 1;
        double P[9], pt[3], Rp[9], tp[3], a[3];
        for (int i = 0; i < 9; i++) P[i] = AT(table, j, J_ROT + i);
        for (int i = 0; i < 3; i++) {
            pt[i] = AT(table, j, J_T + i);
            a[i] = AT(table, j, J_AXIS + i);
        }
        if (parent < 0) {
            memcpy(Rp, P, sizeof(Rp));
            memcpy(tp, pt, sizeof(tp));
        } else {
            mm(R[parent], P, Rp);
            mv(R[parent], pt, tp);
            for (int i = 0; i < 3; i++) tp[i] += t[parent][i];
        }
        const double c = cos(V(q, j)), sn = sin(V(q, j));
        double *Rj = R[j];
        if (a[0] == 0.0 && a[1] == 0.0 && (a[2] == 1.0 || a[2] == -1.0)) {
            const double s_ = a[2] * sn;
            for (int i = 0; i < 3; i++) {
                const double x = Rp[3 * i], y = Rp[3 * i + 1];
                Rj[3 * i] = c * x + s_ * y;
                Rj[3 * i + 1] = -s_ * x + c * y;
                Rj[3 * i + 2] = Rp[3 * i + 2];
            }
        } else if (a[1] == 0.0 && a[2] == 0.0 && (a[0] == 1.0 || a[0] == -1.0)) {
            const double s_ = a[0] * sn;
            for (int i = 0; i < 3; i++) {
                const double y = Rp[3 * i + 1], z = Rp[3 * i + 2];
                Rj[3 * i] = Rp[3 * i];
                Rj[3 * i + 1] = c * y + s_ * z;
                Rj[3 * i + 2] = -s_ * y + c * z;
            }
        } else if (a[0] == 0.0 && a[2] == 0.0 && (a[1] == 1.0 || a[1] == -1.0)) {
            const double s_ = a[1] * sn;
            for (int i = 0; i < 3; i++) {
                const double x = Rp[3 * i], z = Rp[3 * i + 2];
                Rj[3 * i] = c * x - s_ * z;
                Rj[3 * i + 1] = Rp[3 * i + 1];
                Rj[3 * i + 2] = s_ * x + c * z;
            }
        } else { /* Rot = c I + s [a]x + (1 - c) a a^T */
            const double k = 1.0 - c;
            const double Rot[9] = {c + k * a[0] * a[0], k * a[0] * a[1] - sn * a[2], k * a[0] * a[2] + sn * a[1],
                                   k * a[1] * a[0] + sn * a[2], c + k * a[1] * a[1], k * a[1] * a[2] - sn * a[0],
                                   k * a[2] * a[0] - sn * a[1], k * a[2] * a[1] + sn * a[0], c + k * a[2] * a[2]};
            mm(Rp, Rot, Rj);
        }
        memcpy(t[j], tp, sizeof(tp));
        mv(Rj, a, w[j]);
    }
}

/* The hand frames' poses and LOCAL_WORLD_ALIGNED Jacobians at q (the Composer's own
 * kinematics; PinocchioQPBackend.compute_frames is its readable twin): the joint frames
 * (joint_frames), then per hand o_M_f = o_M_i M_f (M_f the frame's placement in its joint
 * i) and, over the joints j moving it (ancestor), the column
 * [w_j x (p - o_j); w_j] (p the frame's origin, o_j and w_j joint j's origin and axis in
 * the root frame); the other columns are 0. */
static void hand_kinematics(Mat table, Mat q, Mat frames, const unsigned char ancestor[][MAX_N],
                            Mat TL, Mat TR, Mat JL, Mat JR) {
    double R[MAX_N][9], t[MAX_N][3], w[MAX_N][3];
    joint_frames(table, q, R, t, w);
    const int joints = (int)table.rows;
    for (int h = 0; h < 2; h++) {
        Mat T = h ? TR : TL, J = h ? JR : JL;
        const int i = (int)AT(frames, h, F_JOINT) - 1;
        double Rf[9], tf[3], Ro[9], p[3];
        for (int a = 0; a < 9; a++) Rf[a] = AT(frames, h, F_ROT + a);
        for (int a = 0; a < 3; a++) tf[a] = AT(frames, h, F_T + a);
        if (i < 0) { /* on the root frame */
            memcpy(Ro, Rf, sizeof(Ro));
            memcpy(p, tf, sizeof(p));
        } else {
            mm(R[i], Rf, Ro);
            mv(R[i], tf, p);
            for (int a = 0; a < 3; a++) p[a] += t[i][a];
        }
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++) AT(T, a, b) = Ro[3 * a + b];
            AT(T, a, 3) = p[a];
            AT(T, 3, a) = 0.0;
        }
        AT(T, 3, 3) = 1.0;
        double *row[6];
        for (int a = 0; a < 6; a++) row[a] = J.p + a * J.rs;
        for (int j = 0; j < joints; j++) {
            if (!ancestor[h][j]) {
                for (int a = 0; a < 6; a++) row[a][j] = 0.0;
                continue;
            }
            const double *wj = w[j];
            const double d[3] = {p[0] - t[j][0], p[1] - t[j][1], p[2] - t[j][2]};
            row[0][j] = wj[1] * d[2] - wj[2] * d[1];
            row[1][j] = wj[2] * d[0] - wj[0] * d[2];
            row[2][j] = wj[0] * d[1] - wj[1] * d[0];
            row[3][j] = wj[0];
            row[4][j] = wj[1];
            row[5][j] = wj[2];
        }
    }
}

/* ---- obstacle clearance ---------------------------------------------------------------- */
/* Clearance: ObstacleClearance.fill for a tree of revolute joints (any axes): its
 * own forward kinematics of the joint frames from q (o_M_j = o_M_parent M_j Rot(a_j, q_j)),
 * the pairs (obstacle sphere, capsule of the collision cover - qpdual.control.collision_cover,
 * every collision shape of the robot - or held parcel box) within the influence
 * distance with the same culling and order, the closest `capacity` (stable sort), and
 * their rows n . (w_j x (c - o_j)) over the ancestors j of the body (w_j its axis) (the rows
 * n^T J_v + (r x n)^T J_w of the Python path, written out), bounds
 * min(0, -xi (d - d_s) / dt) <= row dq. */
#define CL_MAX_PAIRS 64

typedef struct { double d, dist; double c[3], s[3]; int body, joint, obstacle; long order; } ClPair;

enum { CL_JOINTS, CL_CAPSULES, CL_ARMS, CL_ENTRIES, CL_PARCEL, CL_ROWS, CL_LOWER, CL_UPPER,
       CL_PAIRS, CL_COUNT };

typedef struct {
    PyObject_HEAD
    Views views;
    Mat m[CL_COUNT];
    double influence, safety, damping;
    int capacity, first, ncols, hand_joint, ncaps, narms, nentries, njoints;
} Clearance;

static void Clearance_dealloc(Clearance *self) {
    release_views(&self->views);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static Py_ssize_t rows_of(PyObject *obj) {
    Py_ssize_t rows, cols;
    return shape2(obj, &rows, &cols) ? -1 : rows;
}

static Py_ssize_t cols_of(PyObject *obj) {
    Py_ssize_t rows, cols;
    return shape2(obj, &rows, &cols) ? -1 : cols;
}

/* Every capsule's joint in 1 .. joints. */
static int check_capsule_joints(Mat caps, int joints) {
    for (Py_ssize_t c = 0; c < caps.rows; c++) {
        const double joint = AT(caps, c, 0);
        if (!(joint >= 1 && joint <= joints)) {
            PyErr_Format(PyExc_ValueError, "capsules: row %zd: joint out of range 1 .. %d", c, joints);
            return -1;
        }
    }
    return 0;
}

static int Clearance_init(Clearance *self, PyObject *args, PyObject *kwds) {
    /* Clearance(*, joints (nj, J_SIZE), capsules (nc, 8), arms (na, 2), entries (ne, 3),
     *           parcel (P_SIZE,), rows (capacity, ncols), lower (capacity,),
     *           upper (capacity,), pairs (capacity, 2), influence, safety, damping,
     *           first_column, hand_joint)
     * joints: the joint table (LAYOUTS["joint"]) of the model's nj joints, q (nj,);
     * capsules: the cover, CollisionCover.table(): joint, a (3), b (3) in the joint frame,
     * radius; arms: per unbranched chain (torso, each arm) its first joint and reach;
     * entries: chain index, joint, bound radius; parcel: LAYOUTS["parcel"]; pairs (out):
     * d, body (capsule index, -1 parcel) of the rows. */
    static char *kwlist[] = {"joints", "capsules", "arms", "entries", "parcel", "rows", "lower",
                             "upper", "pairs", "influence", "safety", "damping", "first_column",
                             "hand_joint", NULL};
    PyObject *o[CL_COUNT];
    double influence, safety, damping;
    int first, hand_joint;
    release_views(&self->views);
    if (keywords_only(args, "Clearance") ||
        !PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOOOdddii", kwlist, &o[CL_JOINTS],
                                     &o[CL_CAPSULES], &o[CL_ARMS], &o[CL_ENTRIES], &o[CL_PARCEL],
                                     &o[CL_ROWS], &o[CL_LOWER], &o[CL_UPPER], &o[CL_PAIRS],
                                     &influence, &safety, &damping, &first, &hand_joint))
        return -1;
    Py_ssize_t nj = rows_of(o[CL_JOINTS]), nc = rows_of(o[CL_CAPSULES]),
               na = rows_of(o[CL_ARMS]), ne = rows_of(o[CL_ENTRIES]), cap = rows_of(o[CL_ROWS]);
    if (nj < 0 || nc < 0 || na < 0 || ne < 0 || cap < 0) {
        PyErr_SetString(PyExc_ValueError, "Clearance: joints, capsules, arms, entries and rows must be 2-D arrays");
        return -1;
    }
    if (check_joints((long)nj, "joints")) return -1;
    if (cap > CL_MAX_PAIRS) {
        PyErr_Format(PyExc_ValueError, "rows: at most %d obstacle rows", CL_MAX_PAIRS);
        return -1;
    }
    Py_ssize_t cap_rows = 0, ncols = 0;
    if (shape2(o[CL_ROWS], &cap_rows, &ncols)) return -1; /* (a 2-D buffer: checked above) */
    if (first < 0 || first + ncols > nj || hand_joint < 1 || hand_joint > nj) {
        PyErr_Format(PyExc_ValueError, "Clearance: inconsistent columns (first %d, %zd columns) "
                     "or hand joint %d for %zd joints", first, ncols, hand_joint, nj);
        return -1;
    }
    Views *v = &self->views;
    if (get_array(v, o[CL_JOINTS], "joints", nj, J_SIZE, 0, &self->m[CL_JOINTS]) ||
        get_array(v, o[CL_CAPSULES], "capsules", nc, 8, 0, &self->m[CL_CAPSULES]) ||
        get_array(v, o[CL_ARMS], "arms", na, 2, 0, &self->m[CL_ARMS]) ||
        get_array(v, o[CL_ENTRIES], "entries", ne, 3, 0, &self->m[CL_ENTRIES]) ||
        get_array(v, o[CL_PARCEL], "parcel", P_SIZE, -1, 0, &self->m[CL_PARCEL]) ||
        get_array(v, o[CL_ROWS], "rows", cap, ncols, 1, &self->m[CL_ROWS]) ||
        get_array(v, o[CL_LOWER], "lower", cap, -1, 1, &self->m[CL_LOWER]) ||
        get_array(v, o[CL_UPPER], "upper", cap, -1, 1, &self->m[CL_UPPER]) ||
        get_array(v, o[CL_PAIRS], "pairs", cap, 2, 1, &self->m[CL_PAIRS]) ||
        check_joint_table(self->m[CL_JOINTS], "joints") ||
        check_capsule_joints(self->m[CL_CAPSULES], (int)nj)) {
        release_views(v);
        return -1;
    }
    for (Py_ssize_t a = 0; a < na; a++)
        if (!(AT(self->m[CL_ARMS], a, 0) >= 1 && AT(self->m[CL_ARMS], a, 0) <= nj)) {
            PyErr_Format(PyExc_ValueError, "arms: row %zd: joint out of range", a);
            release_views(v);
            return -1;
        }
    for (Py_ssize_t e = 0; e < ne; e++)
        if (!(AT(self->m[CL_ENTRIES], e, 1) >= 1 && AT(self->m[CL_ENTRIES], e, 1) <= nj)) {
            PyErr_Format(PyExc_ValueError, "entries: row %zd: joint out of range", e);
            release_views(v);
            return -1;
        }
    self->influence = influence;
    self->safety = safety;
    self->damping = damping;
    self->capacity = (int)cap;
    self->first = first;
    self->ncols = (int)ncols;
    self->hand_joint = hand_joint;
    self->ncaps = (int)nc;
    self->narms = (int)na;
    self->nentries = (int)ne;
    self->njoints = (int)nj;
    return 0;
}

static double dist3(const double *a, const double *b) {
    const double x = a[0] - b[0], y = a[1] - b[1], z = a[2] - b[2];
    return sqrt(x * x + y * y + z * z);
}

/* keep the `capacity` smallest d, stable (insertion after equal d) */
static void keep_pair(ClPair *kept, int *count, int capacity, const ClPair *pair) {
    int k = *count;
    if (k == capacity) {
        if (!(pair->d < kept[k - 1].d)) return;
        k--;
    } else {
        (*count)++;
    }
    while (k > 0 && kept[k - 1].d > pair->d) {
        kept[k] = kept[k - 1];
        k--;
    }
    kept[k] = *pair;
}

static PyObject *Clearance_fill(Clearance *self, PyObject *const *args, Py_ssize_t nargs) {
    /* fill(q (joints,), hand_pose (4, 4), obstacles (m, 4) or (m, 7), dt, rows_used) -> count
     * obstacles: [x, y, z, radius] or [x, y, z, radius, vx, vy, vz] (velocity m/s) */
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "fill: expected 5 arguments");
        return NULL;
    }
    if (self->views.count == 0) {
        PyErr_SetString(PyExc_RuntimeError, "Clearance: not initialised");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat q, H, obs;
    double dt;
    long used;
    Py_ssize_t m = rows_of(args[2]), ocols = cols_of(args[2]);
    if (m < 0 || (ocols != 4 && ocols != 7)) {
        PyErr_SetString(PyExc_ValueError, "obstacles: expected an (m, 4) or (m, 7) float64 array");
        return NULL;
    }
    if (get_array(&v, args[0], "q", self->njoints, -1, 0, &q) ||
        get_array(&v, args[1], "hand_pose", 4, 4, 0, &H) ||
        get_array(&v, args[2], "obstacles", m, ocols, 0, &obs) ||
        get_double(args[3], "dt", &dt) || get_int(args[4], "rows_used", &used))
        goto done;
    {
        const Mat *mm_ = self->m;
        /* forward kinematics of the joint frames (index j = joint j + 1) */
        double R[MAX_N][9], t[MAX_N][3], axes[MAX_N][3];
        joint_frames(mm_[CL_JOINTS], q, R, t, axes);
        const double influence = self->influence;
        ClPair kept[CL_MAX_PAIRS];
        int count = 0;
        long order = 0;
        const Mat parcel = mm_[CL_PARCEL];
        const int has_parcel = V(parcel, P_PRESENT) != 0.0;
        double hand_R[9], hand_t[3], box_R[9] = {0.0}, box_c[3] = {0.0}, centre[3] = {0.0};
        for (int i = 0; i < 3; i++) {
            for (int j = 0; j < 3; j++) hand_R[3 * i + j] = AT(H, i, j);
            hand_t[i] = AT(H, i, 3);
        }
        if (has_parcel) {
            double PR[9], Pt[3];
            for (int i = 0; i < 9; i++) PR[i] = V(parcel, P_ROT + i);
            for (int i = 0; i < 3; i++) Pt[i] = V(parcel, P_T + i);
            mv(hand_R, Pt, centre);
            for (int i = 0; i < 3; i++) centre[i] += hand_t[i];
            mm(hand_R, PR, box_R);
            memcpy(box_c, centre, sizeof(centre));
        }
        for (Py_ssize_t k = 0; k < m; k++) {
            const double point[3] = {AT(obs, k, 0), AT(obs, k, 1), AT(obs, k, 2)};
            const double r_o = AT(obs, k, 3);
            unsigned char alive[MAX_N + 1] = {0};
            int any = 0;
            for (int a = 0; a < self->narms; a++) {
                const int root = (int)AT(mm_[CL_ARMS], a, 0);
                if (dist3(t[root - 1], point) - AT(mm_[CL_ARMS], a, 1) - r_o >= influence) continue;
                for (int e = 0; e < self->nentries; e++) {
                    if ((int)AT(mm_[CL_ENTRIES], e, 0) != a) continue;
                    const int joint = (int)AT(mm_[CL_ENTRIES], e, 1);
                    if (dist3(t[joint - 1], point) - AT(mm_[CL_ENTRIES], e, 2) - r_o < influence) {
                        alive[joint] = 1;
                        any = 1;
                    }
                }
            }
            if (any) {
                for (int ci = 0; ci < self->ncaps; ci++) {
                    const int joint = (int)AT(mm_[CL_CAPSULES], ci, 0);
                    if (!alive[joint]) continue;
                    const double *Rj = R[joint - 1], *oj = t[joint - 1];
                    double al[3], bl[3], a[3], b[3];
                    for (int i = 0; i < 3; i++) {
                        al[i] = AT(mm_[CL_CAPSULES], ci, 1 + i);
                        bl[i] = AT(mm_[CL_CAPSULES], ci, 4 + i);
                    }
                    mv(Rj, al, a);
                    mv(Rj, bl, b);
                    for (int i = 0; i < 3; i++) {
                        a[i] += oj[i];
                        b[i] += oj[i];
                    }
                    const double ux = b[0] - a[0], uy = b[1] - a[1], uz = b[2] - a[2];
                    const double length2 = ux * ux + uy * uy + uz * uz;
                    double tt = 0.0;
                    if (length2 > 0.0) {
                        tt = ((point[0] - a[0]) * ux + (point[1] - a[1]) * uy + (point[2] - a[2]) * uz) / length2;
                        tt = tt < 0.0 ? 0.0 : (tt > 1.0 ? 1.0 : tt);
                    }
                    ClPair pair;
                    pair.c[0] = a[0] + tt * ux;
                    pair.c[1] = a[1] + tt * uy;
                    pair.c[2] = a[2] + tt * uz;
                    const double distance = dist3(pair.c, point);
                    const double d = distance - r_o - AT(mm_[CL_CAPSULES], ci, 7);
                    if (d < influence && distance > 0.0) {
                        pair.d = d;
                        pair.dist = distance;
                        memcpy(pair.s, point, sizeof(point));
                        pair.body = ci;
                        pair.joint = joint;
                        pair.obstacle = (int)k;
                        pair.order = order++;
                        keep_pair(kept, &count, self->capacity, &pair);
                    }
                }
            }
            if (has_parcel) {
                if (dist3(centre, point) - V(parcel, P_BOUND) - r_o >= influence) continue;
                double w[3] = {point[0] - box_c[0], point[1] - box_c[1], point[2] - box_c[2]};
                double local[3], clamped[3];
                mv_t(box_R, w, local);
                int inside = 1;
                for (int i = 0; i < 3; i++) {
                    const double h = V(parcel, P_HALF + i);
                    double x = local[i] > -h ? local[i] : -h;
                    x = x < h ? x : h;
                    clamped[i] = x;
                    if (x != local[i]) inside = 0;
                }
                if (inside) {
                    int axis = 0;
                    double best = V(parcel, P_HALF) - fabs(local[0]);
                    for (int i = 1; i < 3; i++) {
                        const double gap = V(parcel, P_HALF + i) - fabs(local[i]);
                        if (gap < best) {
                            best = gap;
                            axis = i;
                        }
                    }
                    clamped[axis] = local[axis] >= 0.0 ? V(parcel, P_HALF + axis) : -V(parcel, P_HALF + axis);
                }
                ClPair pair;
                mv(box_R, clamped, pair.c);
                for (int i = 0; i < 3; i++) pair.c[i] += box_c[i];
                const double distance = dist3(pair.c, point);
                const double d = (inside ? -distance : distance) - r_o;
                if (d < influence && distance > 0.0) {
                    pair.d = d;
                    pair.dist = inside ? -distance : distance;
                    memcpy(pair.s, point, sizeof(point));
                    pair.body = -1;
                    pair.joint = self->hand_joint;
                    pair.obstacle = (int)k;
                    pair.order = order++;
                    keep_pair(kept, &count, self->capacity, &pair);
                }
            }
        }
        /* the rows */
        Mat rows = mm_[CL_ROWS];
        const int first = self->first, ncols = self->ncols;
        for (int k = 0; k < count; k++) {
            const ClPair *p = &kept[k];
            const double inv = 1.0 / p->dist;
            const double n[3] = {(p->c[0] - p->s[0]) * inv, (p->c[1] - p->s[1]) * inv,
                                 (p->c[2] - p->s[2]) * inv};
            double row[MAX_N] = {0.0};
            for (int j = p->joint; j >= 1; j = (int)AT(mm_[CL_JOINTS], j - 1, J_PARENT)) {
                const double *z = axes[j - 1], *oj = t[j - 1];
                const double r[3] = {p->c[0] - oj[0], p->c[1] - oj[1], p->c[2] - oj[2]};
                const double zx[3] = {z[1] * r[2] - z[2] * r[1], z[2] * r[0] - z[0] * r[2],
                                      z[0] * r[1] - z[1] * r[0]};
                row[j - 1] = n[0] * zx[0] + n[1] * zx[1] + n[2] * zx[2];
            }
            double *out = rows.p + (Py_ssize_t)k * rows.rs;
            for (int j = 0; j < ncols; j++) out[j] = row[first + j];
            const double bound = -self->damping * (p->d - self->safety) / dt;
            double approach = 0.0; /* the obstacle's speed toward the body, n . v_o, when > 0 */
            if (ocols == 7) {
                const Py_ssize_t o = p->obstacle;
                approach = n[0] * AT(obs, o, 4) + n[1] * AT(obs, o, 5) + n[2] * AT(obs, o, 6);
                if (approach < 0.0) approach = 0.0;
            }
            mm_[CL_LOWER].p[k] = (bound < 0.0 ? bound : 0.0) + approach;
            mm_[CL_UPPER].p[k] = INFINITY;
            AT(mm_[CL_PAIRS], k, 0) = p->d;
            AT(mm_[CL_PAIRS], k, 1) = p->body;
        }
        for (int k = count; k < used && k < self->capacity; k++) {
            double *out = rows.p + (Py_ssize_t)k * rows.rs;
            for (int j = 0; j < ncols; j++) out[j] = 0.0;
            out[0] = 1.0;
            mm_[CL_LOWER].p[k] = -INFINITY;
            mm_[CL_UPPER].p[k] = INFINITY;
        }
        result = PyLong_FromLong(count);
    }
done:
    release_views(&v);
    return result;
}

static PyMethodDef Clearance_methods[] = {
    {"fill", (PyCFunction)(void (*)(void))Clearance_fill, METH_FASTCALL,
     "fill(q, hand_pose, obstacles, dt, rows_used) -> count"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject ClearanceType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpdual._kernels.Clearance",
    .tp_basicsize = sizeof(Clearance),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Obstacle clearance rows; fill() writes one tick's.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Clearance_init,
    .tp_dealloc = (destructor)Clearance_dealloc,
    .tp_methods = Clearance_methods,
};

/* ---- input check ------------------------------------------------------------------------ */
/* 1 when obj is a float64 buffer of shape (n,) with finite entries, else 0 (no error). */
/* SelfCollision: SelfCollisionAvoidance.fill for a tree of revolute joints (any axes):
 * the joint frames from q as in Clearance, the checked capsule pairs (cover and
 * parcel capsules, SelfCollisionPairs) within the influence distance with the same
 * culling (|m_i - m_j| - slack < d_i), segment distance (Ericson, the clamping of
 * collision_cover.segment_closest_points), order (stable by d, then the end-point rows in
 * their Python order), the closest `capacity`, and their rows
 * n . (w_j x (p - o_j)) over the ancestors j of body i minus the same for body j, bounds
 * min(0, -xi rho / (1 - rho)) <= row dq, rho = (d - d_s) / (d_i - d_s). */
typedef struct { double d, dist; double p[3], q[3]; int i, j; long order; } ScPair;

enum { SC_JOINTS, SC_CAPSULES, SC_PAIRS, SC_ROWS, SC_LOWER, SC_UPPER, SC_OUT, SC_COUNT };

typedef struct {
    PyObject_HEAD
    Views views;
    Mat m[SC_COUNT];
    double influence, safety, speed, ends;
    int capacity, first, ncols, ncaps, npairs, njoints;
    ScPair *buffer; /* npairs + 4 capacity candidates */
    double *points; /* ncaps x 9: a, b, mid in the root frame */
    double *slack;  /* per pair */
} SelfCollision;

static void SelfCollision_dealloc(SelfCollision *self) {
    release_views(&self->views);
    PyMem_Free(self->buffer);
    PyMem_Free(self->points);
    PyMem_Free(self->slack);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int SelfCollision_init(SelfCollision *self, PyObject *args, PyObject *kwds) {
    /* SelfCollision(*, joints (nj, J_SIZE), capsules (nc, 8), pairs (np, 2),
     *               rows (capacity, ncols), lower (capacity,), upper (capacity,),
     *               out (capacity, 3), influence, safety, speed, end_tolerance, first_column)
     * joints: the joint table (LAYOUTS["joint"]), q (nj,); capsules: joint, a (3), b (3) in
     * the joint frame, radius; pairs: capsule indices; out: d, i, j of the rows. */
    static char *kwlist[] = {"joints", "capsules", "pairs", "rows", "lower", "upper", "out",
                             "influence", "safety", "speed", "end_tolerance", "first_column",
                             NULL};
    PyObject *o[SC_COUNT];
    double influence, safety, speed, ends;
    int first;
    release_views(&self->views);
    if (keywords_only(args, "SelfCollision") ||
        !PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOOddddi", kwlist, &o[SC_JOINTS],
                                     &o[SC_CAPSULES], &o[SC_PAIRS], &o[SC_ROWS], &o[SC_LOWER],
                                     &o[SC_UPPER], &o[SC_OUT], &influence, &safety, &speed,
                                     &ends, &first))
        return -1;
    Py_ssize_t nj = rows_of(o[SC_JOINTS]), nc = rows_of(o[SC_CAPSULES]),
               np_ = rows_of(o[SC_PAIRS]), cap = rows_of(o[SC_ROWS]);
    if (nj < 0 || nc < 0 || np_ < 0 || cap < 0) {
        PyErr_SetString(PyExc_ValueError, "SelfCollision: joints, capsules, pairs and rows must be 2-D arrays");
        return -1;
    }
    if (check_joints((long)nj, "joints")) return -1;
    Py_ssize_t cap_rows = 0, ncols = 0;
    if (shape2(o[SC_ROWS], &cap_rows, &ncols)) return -1;
    if (first < 0 || first + ncols > nj || cap < 1 || !(safety < influence)) {
        PyErr_Format(PyExc_ValueError, "SelfCollision: inconsistent columns (first %d, %zd "
                     "columns for %zd joints), capacity or distances", first, ncols, nj);
        return -1;
    }
    Views *v = &self->views;
    if (get_array(v, o[SC_JOINTS], "joints", nj, J_SIZE, 0, &self->m[SC_JOINTS]) ||
        get_array(v, o[SC_CAPSULES], "capsules", nc, 8, 0, &self->m[SC_CAPSULES]) ||
        get_array(v, o[SC_PAIRS], "pairs", np_, 2, 0, &self->m[SC_PAIRS]) ||
        get_array(v, o[SC_ROWS], "rows", cap, ncols, 1, &self->m[SC_ROWS]) ||
        get_array(v, o[SC_LOWER], "lower", cap, -1, 1, &self->m[SC_LOWER]) ||
        get_array(v, o[SC_UPPER], "upper", cap, -1, 1, &self->m[SC_UPPER]) ||
        get_array(v, o[SC_OUT], "out", cap, 3, 1, &self->m[SC_OUT]) ||
        check_joint_table(self->m[SC_JOINTS], "joints") ||
        check_capsule_joints(self->m[SC_CAPSULES], (int)nj)) {
        release_views(v);
        return -1;
    }
    for (Py_ssize_t k = 0; k < np_; k++) {
        const double i = AT(self->m[SC_PAIRS], k, 0), j = AT(self->m[SC_PAIRS], k, 1);
        if (!(i >= 0 && i < nc && j >= 0 && j < nc)) {
            PyErr_SetString(PyExc_ValueError, "pairs: capsule index out of range");
            release_views(v);
            return -1;
        }
    }
    PyMem_Free(self->buffer);
    PyMem_Free(self->points);
    PyMem_Free(self->slack);
    self->buffer = PyMem_Malloc(sizeof(ScPair) * (size_t)(np_ + 4 * cap + 1));
    self->points = PyMem_Malloc(sizeof(double) * 9 * (size_t)(nc + 1));
    self->slack = PyMem_Malloc(sizeof(double) * (size_t)(np_ + 1));
    if (!self->buffer || !self->points || !self->slack) {
        PyErr_NoMemory();
        release_views(v);
        return -1;
    }
    for (Py_ssize_t k = 0; k < np_; k++) {
        double s = 0.0;
        for (int side = 0; side < 2; side++) {
            const int c = (int)AT(self->m[SC_PAIRS], k, side);
            double u[3];
            for (int x = 0; x < 3; x++) u[x] = AT(self->m[SC_CAPSULES], c, 4 + x) - AT(self->m[SC_CAPSULES], c, 1 + x);
            s += 0.5 * sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) + AT(self->m[SC_CAPSULES], c, 7);
        }
        self->slack[k] = s;
    }
    self->influence = influence;
    self->safety = safety;
    self->speed = speed;
    self->ends = ends;
    self->capacity = (int)cap;
    self->first = first;
    self->ncols = (int)ncols;
    self->ncaps = (int)nc;
    self->npairs = (int)np_;
    self->njoints = (int)nj;
    return 0;
}

static double clamp01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }

/* collision_cover.segment_closest_points */
static double segment_points(const double *a0, const double *a1, const double *b0,
                             const double *b1, double *p, double *q) {
    const double u[3] = {a1[0] - a0[0], a1[1] - a0[1], a1[2] - a0[2]};
    const double v[3] = {b1[0] - b0[0], b1[1] - b0[1], b1[2] - b0[2]};
    const double w[3] = {a0[0] - b0[0], a0[1] - b0[1], a0[2] - b0[2]};
    const double a = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    const double e = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    const double f = v[0] * w[0] + v[1] * w[1] + v[2] * w[2];
    const double eps = 1e-18;
    double s, t;
    if (a <= eps && e <= eps) {
        s = t = 0.0;
    } else if (a <= eps) {
        s = 0.0;
        t = clamp01(f / e);
    } else {
        const double c = u[0] * w[0] + u[1] * w[1] + u[2] * w[2];
        if (e <= eps) {
            t = 0.0;
            s = clamp01(-c / a);
        } else {
            const double b = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            const double den = a * e - b * b;
            s = den > eps * a * e ? clamp01((b * f - c * e) / den) : 0.0;
            t = (b * s + f) / e;
            if (t < 0.0) {
                t = 0.0;
                s = clamp01(-c / a);
            } else if (t > 1.0) {
                t = 1.0;
                s = clamp01((b - c) / a);
            }
        }
    }
    for (int x = 0; x < 3; x++) {
        p[x] = a0[x] + s * u[x];
        q[x] = b0[x] + t * v[x];
    }
    return dist3(p, q);
}

static int sc_before(const ScPair *x, const ScPair *y) {
    return x->d < y->d || (x->d == y->d && x->order < y->order);
}

static void sc_sort(ScPair *items, int n) { /* insertion sort: stable, n small */
    for (int k = 1; k < n; k++) {
        ScPair item = items[k];
        int m = k;
        while (m > 0 && sc_before(&item, &items[m - 1])) {
            items[m] = items[m - 1];
            m--;
        }
        items[m] = item;
    }
}

static void sc_row_side(const double axes[][3], const double t[][3], const Mat table,
                        int joint, const double *point, const double *n, double sign,
                        double *row) {
    for (int j = joint; j >= 1; j = (int)AT(table, j - 1, J_PARENT)) {
        const double *z = axes[j - 1], *oj = t[j - 1];
        const double r[3] = {point[0] - oj[0], point[1] - oj[1], point[2] - oj[2]};
        const double zx[3] = {z[1] * r[2] - z[2] * r[1], z[2] * r[0] - z[0] * r[2],
                              z[0] * r[1] - z[1] * r[0]};
        row[j - 1] += sign * (n[0] * zx[0] + n[1] * zx[1] + n[2] * zx[2]);
    }
}

static PyObject *SelfCollision_fill(SelfCollision *self, PyObject *const *args, Py_ssize_t nargs) {
    /* fill(q (joints,), rows_used) -> count */
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "fill: expected 2 arguments");
        return NULL;
    }
    if (self->views.count == 0) {
        PyErr_SetString(PyExc_RuntimeError, "SelfCollision: not initialised");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat q;
    long used;
    if (get_array(&v, args[0], "q", self->njoints, -1, 0, &q) || get_int(args[1], "rows_used", &used))
        goto done;
    {
        const Mat *mm_ = self->m;
        double R[MAX_N][9], t[MAX_N][3], axes[MAX_N][3];
        joint_frames(mm_[SC_JOINTS], q, R, t, axes);
        const Mat caps = mm_[SC_CAPSULES];
        for (int c = 0; c < self->ncaps; c++) {
            const int joint = (int)AT(caps, c, 0);
            const double *Rj = R[joint - 1], *oj = t[joint - 1];
            double al[3], bl[3], ml[3];
            for (int i = 0; i < 3; i++) {
                al[i] = AT(caps, c, 1 + i);
                bl[i] = AT(caps, c, 4 + i);
                ml[i] = 0.5 * (al[i] + bl[i]);
            }
            double *P = self->points + 9 * c;
            mv(Rj, al, P);
            mv(Rj, bl, P + 3);
            mv(Rj, ml, P + 6);
            for (int i = 0; i < 3; i++) {
                P[i] += oj[i];
                P[3 + i] += oj[i];
                P[6 + i] += oj[i];
            }
        }
        const double influence = self->influence;
        ScPair *found = self->buffer;
        int count = 0;
        for (int k = 0; k < self->npairs; k++) {
            const int i = (int)AT(mm_[SC_PAIRS], k, 0), j = (int)AT(mm_[SC_PAIRS], k, 1);
            const double *Pi = self->points + 9 * i, *Pj = self->points + 9 * j;
            if (dist3(Pi + 6, Pj + 6) - self->slack[k] >= influence) continue;
            ScPair pair;
            const double distance = segment_points(Pi, Pi + 3, Pj, Pj + 3, pair.p, pair.q);
            const double d = distance - AT(caps, i, 7) - AT(caps, j, 7);
            if (d < influence && distance > 0.0) {
                pair.d = d;
                pair.dist = distance;
                pair.i = i;
                pair.j = j;
                pair.order = k;
                found[count++] = pair;
            }
        }
        sc_sort(found, count);
        for (int k = 0; k < count; k++) found[k].order = k;
        /* end points of the pairs that can make the budget, in the Python order */
        const double last = count >= self->capacity ? found[self->capacity - 1].d : INFINITY;
        int top = 0;
        while (top < count && found[top].d <= last) top++;
        const double ends = self->ends;
        int total = count;
        for (int block = 0; block < 4; block++) {
            for (int k = 0; k < top; k++) {
                const ScPair *pair = &found[k];
                const double *Pi = self->points + 9 * pair->i, *Pj = self->points + 9 * pair->j;
                const double *point = block == 0 ? Pi : block == 1 ? Pi + 3 : block == 2 ? Pj : Pj + 3;
                const double *s0 = block < 2 ? Pj : Pi, *s1 = block < 2 ? Pj + 3 : Pi + 3;
                const double *own = block < 2 ? pair->p : pair->q;
                double self_point[3], other[3];
                const double e = segment_points(point, point, s0, s1, self_point, other);
                const double mx = point[0] - own[0], my = point[1] - own[1], mz = point[2] - own[2];
                if (e - pair->dist < ends && e > 0.0 && mx * mx + my * my + mz * mz > ends * ends) {
                    ScPair extra;
                    extra.d = e - (AT(caps, pair->i, 7) + AT(caps, pair->j, 7));
                    extra.dist = e;
                    extra.i = pair->i;
                    extra.j = pair->j;
                    extra.order = total;
                    for (int x = 0; x < 3; x++) {
                        extra.p[x] = block < 2 ? point[x] : other[x];
                        extra.q[x] = block < 2 ? other[x] : point[x];
                    }
                    found[total++] = extra;
                }
            }
        }
        if (total > count) sc_sort(found, total);
        if (total > self->capacity) total = self->capacity;
        Mat rows = mm_[SC_ROWS];
        const int first = self->first, ncols = self->ncols;
        for (int k = 0; k < total; k++) {
            const ScPair *p = &found[k];
            const double inv = 1.0 / p->dist;
            const double n[3] = {(p->p[0] - p->q[0]) * inv, (p->p[1] - p->q[1]) * inv,
                                 (p->p[2] - p->q[2]) * inv};
            double row[MAX_N] = {0.0};
            sc_row_side(axes, t, mm_[SC_JOINTS], (int)AT(caps, p->i, 0), p->p, n, 1.0, row);
            sc_row_side(axes, t, mm_[SC_JOINTS], (int)AT(caps, p->j, 0), p->q, n, -1.0, row);
            double *out = rows.p + (Py_ssize_t)k * rows.rs;
            for (int j = 0; j < ncols; j++) out[j] = row[first + j];
            double bound = -INFINITY;
            if (p->d < influence) {
                const double rho = (p->d - self->safety) / (influence - self->safety);
                bound = -self->speed * rho / (1.0 - rho);
                bound = bound < 0.0 ? bound : 0.0;
            }
            mm_[SC_LOWER].p[k] = bound;
            mm_[SC_UPPER].p[k] = INFINITY;
            AT(mm_[SC_OUT], k, 0) = p->d;
            AT(mm_[SC_OUT], k, 1) = p->i;
            AT(mm_[SC_OUT], k, 2) = p->j;
        }
        for (int k = total; k < used && k < self->capacity; k++) {
            double *out = rows.p + (Py_ssize_t)k * rows.rs;
            for (int j = 0; j < ncols; j++) out[j] = 0.0;
            out[0] = 1.0;
            mm_[SC_LOWER].p[k] = -INFINITY;
            mm_[SC_UPPER].p[k] = INFINITY;
        }
        result = PyLong_FromLong(total);
    }
done:
    release_views(&v);
    return result;
}

static PyMethodDef SelfCollision_methods[] = {
    {"fill", (PyCFunction)(void (*)(void))SelfCollision_fill, METH_FASTCALL,
     "fill(q, rows_used) -> count"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject SelfCollisionType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpdual._kernels.SelfCollision",
    .tp_basicsize = sizeof(SelfCollision),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Self-collision rows; fill() writes one tick's.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)SelfCollision_init,
    .tp_dealloc = (destructor)SelfCollision_dealloc,
    .tp_methods = SelfCollision_methods,
};

static int finite_vector_buffer(PyObject *obj, Py_ssize_t n) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        return 0;
    }
    int ok = b.ndim == 1 && b.shape[0] == n && b.itemsize == 8 && b.format != NULL &&
             strcmp(b.format, "d") == 0 && b.strides[0] % 8 == 0;
    if (ok) {
        const double *p = (const double *)b.buf;
        const Py_ssize_t st = b.strides[0] / 8;
        for (Py_ssize_t i = 0; i < n && ok; i++) ok = isfinite(p[i * st]);
    }
    PyBuffer_Release(&b);
    return ok;
}

static PyObject *k_finite_joint_vectors(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* finite_joint_vectors(q, dq, n) -> True when both are float64 arrays of shape (n,) with
     * finite entries; False otherwise (the caller then names the problem). */
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "finite_joint_vectors: expected 3 arguments");
        return NULL;
    }
    long n;
    if (get_int(args[2], "n", &n)) return NULL;
    return PyBool_FromLong(finite_vector_buffer(args[0], n) && finite_vector_buffer(args[1], n));
}

static PyObject *k_finite_vector(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* finite_vector(v, n) -> True when v is a float64 array of shape (n,) with finite
     * entries (a skill's output); False otherwise (the caller then looks closer). */
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "finite_vector: expected 2 arguments");
        return NULL;
    }
    long n;
    if (get_int(args[1], "n", &n)) return NULL;
    return PyBool_FromLong(finite_vector_buffer(args[0], n));
}

/* True when obj is a float64 array of 1 or 2 dimensions with finite entries and, with
 * obstacle_rows, a 2-D array of width 4 or 7 whose column 3 (the radii) is >= 0. */
static int finite_array_buffer(PyObject *obj, int obstacle_rows) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        return 0;
    }
    int ok = (b.ndim == 1 || b.ndim == 2) && b.itemsize == 8 && b.format != NULL &&
             strcmp(b.format, "d") == 0;
    for (int k = 0; ok && k < b.ndim; k++) ok = b.strides[k] % 8 == 0;
    Py_ssize_t rows = 1, cols = 0, rs = 0, cs = 0;
    if (ok) {
        if (b.ndim == 1) {
            cols = b.shape[0];
            cs = b.strides[0] / 8;
        } else {
            rows = b.shape[0];
            cols = b.shape[1];
            rs = b.strides[0] / 8;
            cs = b.strides[1] / 8;
        }
        if (obstacle_rows) ok = b.ndim == 2 && (cols == 4 || cols == 7);
    }
    if (ok) {
        const double *p = (const double *)b.buf;
        for (Py_ssize_t i = 0; i < rows && ok; i++) {
            double sum = 0.0;
            for (Py_ssize_t j = 0; j < cols; j++) sum += 0.0 * p[i * rs + j * cs];
            ok = sum == 0.0; /* 0 * x is NaN exactly when x is NaN or inf */
            if (ok && obstacle_rows) ok = p[i * rs + 3 * cs] >= 0.0;
        }
    }
    PyBuffer_Release(&b);
    return ok;
}

static PyObject *k_finite_array(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* finite_array(a) -> True when a is a float64 1-D or 2-D array with finite entries (a
     * sensor's reading); False otherwise (the caller then looks closer). */
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "finite_array: expected 1 argument");
        return NULL;
    }
    return PyBool_FromLong(finite_array_buffer(args[0], 0));
}

static PyObject *k_finite_obstacles(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* finite_obstacles(rows) -> True when rows is a float64 (m, 4) or (m, 7) array
     * with finite entries and radii (column 3) >= 0: the controller's obstacle rows as
     * they are, no empty (all-NaN) slot; False otherwise (the caller then looks closer). */
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "finite_obstacles: expected 1 argument");
        return NULL;
    }
    return PyBool_FromLong(finite_array_buffer(args[0], 1));
}

static PyObject *k_add_difference(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    /* add_difference(out (k,), a (k,), b (k,), weight) -> None: out += weight (a - b), the
     * object reference moved by a skill's pose change (DualArmController). */
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "add_difference: expected 4 arguments (out, a, b, weight)");
        return NULL;
    }
    Views v = {.count = 0};
    PyObject *result = NULL;
    Mat out, a, b;
    double weight;
    Py_ssize_t k;
    if (get_double(args[3], "weight", &weight)) return NULL;
    {
        Py_buffer probe;
        if (PyObject_GetBuffer(args[0], &probe, PyBUF_STRIDES) != 0) return NULL;
        k = probe.ndim == 1 ? probe.shape[0] : -1;
        PyBuffer_Release(&probe);
    }
    if (k < 0) {
        PyErr_SetString(PyExc_ValueError, "out: expected a 1-D float64 array");
        return NULL;
    }
    if (get_array(&v, args[0], "out", k, -1, 1, &out) ||
        get_array(&v, args[1], "a", k, -1, 0, &a) ||
        get_array(&v, args[2], "b", k, -1, 0, &b))
        goto done;
    for (Py_ssize_t i = 0; i < k; i++) V(out, i) += weight * (V(a, i) - V(b, i));
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(&v);
    return result;
}

/* ---- dense QP: the Goldfarb-Idnani dual active-set method ------------------------------- */
/* DenseQP solves
 *
 *   min 1/2 x^T H x + g^T x   s.t.   lower_i <= x_i <= upper_i            (i < n)
 *                                    lower_{n+k} <= C_k x <= upper_{n+k}  (k < rows - equalities)
 *                                    C_k x = upper_{n+k}                  (the last `equalities`
 *                                                                          rows, when asked)
 *
 * with H symmetric positive definite, on the caller's buffers (QPProblem's DAQP layout),
 * by the dual method of D. Goldfarb and A. Idnani, "A numerically stable dual method for
 * solving strictly convex quadratic programs", Math. Programming 27 (1983) 1-33.
 *
 * It starts at the unconstrained minimum x = -H^{-1} g (dual feasible, every multiplier
 * 0) and adds violated constraints one at a time, keeping the active set's multipliers
 * u >= 0; a constraint whose multiplier would turn negative is dropped on the way (a
 * partial step). Any violated constraint may be added next: those active at the last
 * solution first (the last tick's QP is close: few drops), then the largest violation
 * per unit normal |a| (the rows' scales differ). Before each choice x is recomputed
 * from the active set alone, so that the steps' rounding is not taken for a violation. With H = L L^T it works on J = L^{-T} Q (J^T H J = I) and the upper
 * triangular R of J^T N = [R; 0] (N: the active normals, as columns); for a normal a,
 * d = J^T a splits into d1 (the first q entries, q active) and d2 (the rest):
 *   z = J2 d2           primal step direction (the change of x per unit multiplier),
 *   r = R^{-1} d1       the active multipliers' change (u -= t r),
 *   z^T a = |d2|^2      so a is linearly dependent on the active normals when d2 = 0.
 * Adding a constraint rotates d2 onto one entry (Givens rotations of J's columns, R gains
 * a column); dropping one removes its column of R and restores the triangle (rotations of
 * R's rows and J's columns). The equality rows are added first, with signed steps, and
 * never dropped; a dependent equality is skipped when consistent, else infeasible. A row
 * with both sides infinite (|bound| >= 1e30, DAQP's infinity) is skipped; a two-sided row
 * is active on one side at a time. Infeasible: a violated constraint is dependent on the
 * active ones and no active inequality can be dropped (t = inf).
 *
 * Workspace: allocated at construction (J, R, L: 3 n^2; vectors), nothing per call. */
#define QP_INF 1e30
enum { QP_SOLVED = 1, QP_INFEASIBLE = -1, QP_ITERATION_LIMIT = -2, QP_NUMERICAL = -3 };
enum { QP_NONE = 0, QP_LOWER = 1, QP_UPPER = 2, QP_EQUAL = 3 };

typedef struct {
    PyObject_HEAD
    Views views;
    Mat H, g, C, lo, up, out;
    int n, rows, equalities;
    long max_iter, iterations;
    int active;
    double primal_tol;
    double *work; /* J, R, L (n x n, J and R column-major), x, d, z, r (n), u (n + 1),
                   * 1 / |a| of the bounds and rows (n + rows) */
    int *ints;    /* active ids (n), active sides (n), the active side of every bound and row
                   * (n + rows), and the same at the last solution (n + rows) */
} DenseQP;

static void DenseQP_dealloc(DenseQP *self) {
    release_views(&self->views);
    PyMem_Free(self->work);
    PyMem_Free(self->ints);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int DenseQP_init(DenseQP *self, PyObject *args, PyObject *kwds) {
    /* DenseQP(*, n, rows, equalities, hessian (n, n), gradient (n,), matrix (rows, n),
     *         lower (n + rows,), upper (n + rows,), out (n,), max_iter, primal_tol)
     * Only the lower triangle of hessian is read; the equality rows are the last
     * `equalities` of matrix, their right-hand side in upper. */
    static char *kwlist[] = {"n", "rows", "equalities", "hessian", "gradient", "matrix", "lower",
                             "upper", "out", "max_iter", "primal_tol", NULL};
    int n, rows, equalities;
    long max_iter;
    double primal_tol;
    PyObject *oH, *og, *oC, *olo, *oup, *oout;
    release_views(&self->views);
    PyMem_Free(self->work);
    PyMem_Free(self->ints);
    self->work = NULL;
    self->ints = NULL;
    if (keywords_only(args, "DenseQP") ||
        !PyArg_ParseTupleAndKeywords(args, kwds, "iiiOOOOOOld", kwlist, &n, &rows, &equalities,
                                     &oH, &og, &oC, &olo, &oup, &oout, &max_iter, &primal_tol) ||
        check_joints(n, "n"))
        return -1;
    if (rows < 0 || equalities < 0 || equalities > rows) {
        PyErr_Format(PyExc_ValueError, "rows, equalities: expected 0 <= equalities <= rows, got "
                     "rows %d, equalities %d", rows, equalities);
        return -1;
    }
    if (max_iter < 1) {
        PyErr_Format(PyExc_ValueError, "max_iter: expected >= 1, got %ld", max_iter);
        return -1;
    }
    if (!(primal_tol > 0.0 && primal_tol < 1.0)) {
        PyErr_Format(PyExc_ValueError, "primal_tol: expected a value in (0, 1), got %g", primal_tol);
        return -1;
    }
    Views *v = &self->views;
    if (get_array(v, oH, "hessian", n, n, 0, &self->H) ||
        get_array(v, og, "gradient", n, -1, 0, &self->g) ||
        get_array(v, oC, "matrix", rows, n, 0, &self->C) ||
        get_array(v, olo, "lower", n + rows, -1, 0, &self->lo) ||
        get_array(v, oup, "upper", n + rows, -1, 0, &self->up) ||
        get_array(v, oout, "out", n, -1, 1, &self->out))
        goto fail;
    self->work = PyMem_Calloc((size_t)(3 * n * n + 6 * n + 1 + rows), sizeof(double));
    self->ints = PyMem_Calloc((size_t)(4 * n + 2 * rows), sizeof(int));
    if (self->work == NULL || self->ints == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    self->n = n;
    self->rows = rows;
    self->equalities = equalities;
    self->max_iter = max_iter;
    self->primal_tol = primal_tol;
    self->iterations = 0;
    self->active = 0;
    return 0;
fail:
    release_views(v);
    PyMem_Free(self->work);
    PyMem_Free(self->ints);
    self->work = NULL;
    self->ints = NULL;
    return -1;
}

/* a^T x for bound or row i (i < n: x_i) */
static double qp_value(const DenseQP *self, int i, const double *x) {
    const int n = self->n;
    if (i < n) return x[i];
    const Mat C = self->C;
    const int k = i - n;
    double value = 0.0;
    for (int j = 0; j < n; j++) value += AT(C, k, j) * x[j];
    return value;
}

/* d = J^T a, a the normal of bound or row i on `side` (the upper side's is negated) */
static void qp_transform(const DenseQP *self, int i, int side, const double *J, double *d) {
    const int n = self->n;
    const double sign = side == QP_UPPER ? -1.0 : 1.0;
    if (i < n) {
        for (int k = 0; k < n; k++) d[k] = sign * J[k * n + i];
        return;
    }
    double a[MAX_N];
    const Mat C = self->C;
    for (int j = 0; j < n; j++) a[j] = sign * AT(C, i - n, j);
    for (int k = 0; k < n; k++) {
        const double *column = J + k * n;
        double s = 0.0;
        for (int j = 0; j < n; j++) s += column[j] * a[j];
        d[k] = s;
    }
}

/* columns j, j+1 of the column-major n x n matrix J times the rotation [c -s; s c] */
static void qp_rotate_columns(double *J, int n, int j, double c, double s) {
    double *u = J + j * n, *w = u + n;
    for (int i = 0; i < n; i++) {
        const double a = u[i], b = w[i];
        u[i] = c * a + s * b;
        w[i] = c * b - s * a;
    }
}

/* Add the constraint of d = J^T a as the (q+1)-th active one: rotate d[q..n-1] onto d[q]
 * (J's columns alike) and make d[0..q] the new column of R. */
static void qp_add(double *J, double *R, double *d, int n, int q) {
    for (int j = n - 1; j > q; j--) {
        const double a = d[j - 1], b = d[j];
        if (b == 0.0) continue;
        const double h = sqrt(a * a + b * b), c = a / h, s = b / h;
        d[j - 1] = h;
        d[j] = 0.0;
        qp_rotate_columns(J, n, j - 1, c, s);
    }
    memcpy(R + q * n, d, (size_t)(q + 1) * sizeof(double));
}

/* Drop the l-th of the q active constraints; returns q - 1. */
static int qp_drop(DenseQP *self, double *J, double *R, double *u, int *ids, int *sides,
                   int *side_of, int l, int q) {
    const int n = self->n;
    side_of[ids[l]] = QP_NONE;
    for (int j = l; j < q - 1; j++) {
        ids[j] = ids[j + 1];
        sides[j] = sides[j + 1];
        u[j] = u[j + 1];
        memcpy(R + j * n, R + (j + 1) * n, (size_t)(j + 2) * sizeof(double));
    }
    q -= 1;
    /* R is now upper Hessenberg from column l on: rotate rows (j, j+1) back to a triangle */
    for (int j = l; j < q; j++) {
        const double a = R[j * n + j], b = R[j * n + j + 1];
        if (b == 0.0) continue;
        const double h = sqrt(a * a + b * b), c = a / h, s = b / h;
        R[j * n + j] = h;
        R[j * n + j + 1] = 0.0;
        for (int k = j + 1; k < q; k++) {
            const double x1 = R[k * n + j], x2 = R[k * n + j + 1];
            R[k * n + j] = c * x1 + s * x2;
            R[k * n + j + 1] = c * x2 - s * x1;
        }
        qp_rotate_columns(J, n, j, c, s);
    }
    return q;
}

/* The step of the constraint with d = J^T a: z = J2 d2, r = R^{-1} d1; returns |d2|^2
 * and writes |d|^2. */
static double qp_directions(const double *J, const double *R, const double *d, int n, int q,
                            double *z, double *r, double *d_norm2) {
    double d2 = 0.0, d1 = 0.0;
    for (int i = 0; i < n; i++) z[i] = 0.0;
    for (int k = q; k < n; k++) {
        const double dk = d[k];
        d2 += dk * dk;
        if (dk == 0.0) continue;
        const double *column = J + k * n;
        for (int i = 0; i < n; i++) z[i] += dk * column[i];
    }
    for (int i = q - 1; i >= 0; i--) {
        double s = d[i];
        d1 += s * s;
        for (int k = i + 1; k < q; k++) s -= R[k * n + i] * r[k];
        r[i] = s / R[i * n + i];
    }
    *d_norm2 = d1 + d2;
    return d2;
}

/* x recomputed from the active set alone (it is the minimum of the QP with the active
 * constraints as equalities): with x = J y, N^T x = b gives R^T y1 = b and J^T (H x + g)
 * = [R u; 0] gives y2 = -J2^T g. Removes the rounding the steps accumulated. */
static void qp_refine(const DenseQP *self, const double *J, const double *R, const int *ids,
                      const int *sides, int q, double *x, double *y) {
    const int n = self->n;
    for (int i = 0; i < q; i++) {
        const int side = sides[i];
        double b = side == QP_LOWER ? V(self->lo, ids[i]) : V(self->up, ids[i]);
        if (side == QP_UPPER) b = -b;
        const double *column = R + i * n;
        for (int k = 0; k < i; k++) b -= column[k] * y[k];
        y[i] = b / column[i];
    }
    for (int k = q; k < n; k++) {
        const double *column = J + k * n;
        double s = 0.0;
        for (int i = 0; i < n; i++) s += column[i] * V(self->g, i);
        y[k] = -s;
    }
    for (int i = 0; i < n; i++) x[i] = 0.0;
    for (int k = 0; k < n; k++) {
        const double *column = J + k * n;
        for (int i = 0; i < n; i++) x[i] += y[k] * column[i];
    }
}

static int qp_solve(DenseQP *self, int use_equalities) {
    const int n = self->n, m_lin = self->rows - self->equalities;
    const double tol = self->primal_tol;
    double *J = self->work, *R = J + n * n, *L = R + n * n, *x = L + n * n, *d = x + n,
           *z = d + n, *r = z + n, *u = r + n, *inv_norm = u + n + 1;
    int *ids = self->ints, *sides = ids + n, *side_of = sides + n,
        *previous = side_of + n + self->rows;
    const Mat H = self->H, lo = self->lo, up = self->up;
    self->iterations = 0;
    self->active = 0;
    /* H = L L^T (L row-major, lower) */
    double l_max = 0.0, l_min = INFINITY;
    for (int j = 0; j < n; j++) {
        double s = AT(H, j, j);
        for (int k = 0; k < j; k++) s -= L[j * n + k] * L[j * n + k];
        if (!(s > 0.0) || !isfinite(s)) return QP_NUMERICAL;
        const double ljj = sqrt(s), inverse = 1.0 / ljj;
        L[j * n + j] = ljj;
        l_max = ljj > l_max ? ljj : l_max;
        l_min = ljj < l_min ? ljj : l_min;
        for (int i = j + 1; i < n; i++) {
            double t = AT(H, i, j);
            for (int k = 0; k < j; k++) t -= L[i * n + k] * L[j * n + k];
            L[i * n + j] = t * inverse;
        }
    }
    /* J = L^{-T}, column-major: J[k n + i] = J(i, k) = X(k, i), X = L^{-1} row-major. Row k of
     * L X = I: X(k, :) = (e_k - sum_{j<k} L(k, j) X(j, :)) / L(k, k), the sum as axpys of
     * the earlier rows (X(j, i) = 0 for i > j): no chain of divisions. */
    memset(J, 0, (size_t)(n * n) * sizeof(double));
    for (int k = 0; k < n; k++) {
        double *row = J + k * n;
        const double *l_k = L + k * n;
        for (int j = 0; j < k; j++) {
            const double l = l_k[j];
            const double *earlier = J + j * n;
            for (int i = 0; i <= j; i++) row[i] -= l * earlier[i];
        }
        const double inverse = 1.0 / l_k[k];
        for (int i = 0; i < k; i++) row[i] *= inverse;
        row[k] = inverse;
    }
    /* x = -H^{-1} g = -J J^T g */
    for (int k = 0; k < n; k++) {
        double s = 0.0;
        for (int i = 0; i < n; i++) s += J[k * n + i] * V(self->g, i);
        d[k] = s;
    }
    for (int i = 0; i < n; i++) x[i] = 0.0;
    for (int k = 0; k < n; k++)
        for (int i = 0; i < n; i++) x[i] -= d[k] * J[k * n + i];
    memset(side_of, 0, (size_t)(n + self->rows) * sizeof(int));
    /* 1 / |a| of the bounds and rows (the choice of the constraint to add is scale-free) */
    for (int i = 0; i < n; i++) inv_norm[i] = 1.0;
    for (int k = 0; k < m_lin; k++) {
        double norm2 = 0.0;
        for (int j = 0; j < n; j++) norm2 += AT(self->C, k, j) * AT(self->C, k, j);
        inv_norm[n + k] = norm2 > 0.0 ? 1.0 / sqrt(norm2) : 1.0;
    }
    /* linear dependence: |d2| below this fraction of |d| (rounding grows with cond(L)) */
    const double dependence = 1e3 * DBL_EPSILON * n * (l_max / l_min);
    const double dependence2 = dependence * dependence;
    int q = 0;
    if (use_equalities) {
        for (int e = 0; e < self->equalities; e++) {
            const int i = n + m_lin + e;
            const double b = V(up, i);
            if (!isfinite(b)) return QP_NUMERICAL;
            qp_transform(self, i, QP_LOWER, J, d);
            double d_norm2;
            const double d2 = qp_directions(J, R, d, n, q, z, r, &d_norm2);
            double residual = b - qp_value(self, i, x);
            if (isnan(residual) || isnan(d_norm2)) return QP_NUMERICAL;
            self->iterations++;
            if (d2 <= dependence2 * d_norm2) { /* a combination of the earlier ones */
                qp_refine(self, J, R, ids, sides, q, x, r); /* x without the steps' rounding */
                residual = b - qp_value(self, i, x);
                /* consistent to tol, or to the rounding of a^T x (x may be large here) */
                double scale = fabs(b);
                for (int j = 0; j < n; j++) scale += fabs(AT(self->C, i - n, j) * x[j]);
                if (fabs(residual) <= tol + 16.0 * n * DBL_EPSILON * scale) continue;
                return QP_INFEASIBLE;
            }
            const double t = residual / d2;
            for (int k = 0; k < n; k++) x[k] += t * z[k];
            for (int k = 0; k < q; k++) u[k] -= t * r[k];
            qp_add(J, R, d, n, q);
            u[q] = t;
            ids[q] = i;
            sides[q] = QP_EQUAL;
            side_of[i] = QP_EQUAL;
            q++;
        }
    }
    for (;;) {
        /* x of the active set, then the most violated constraint */
        qp_refine(self, J, R, ids, sides, q, x, d);
        double worst = 0.0, s_p = 0.0;
        int p = -1, side = QP_NONE, preferred = 0;
        for (int i = 0; i < n + m_lin; i++) {
            const double l_i = V(lo, i), u_i = V(up, i);
            const int has_lower = l_i > -QP_INF, has_upper = u_i < QP_INF;
            if (!has_lower && !has_upper) {
                if (isnan(l_i) || isnan(u_i)) return QP_NUMERICAL;
                continue;
            }
            const double value = qp_value(self, i, x);
            if (isnan(value) || isnan(l_i) || isnan(u_i)) return QP_NUMERICAL;
            /* violated by more than tol: the last solve's active ones first, then the
             * largest violation per unit normal */
            const double below = value - l_i, above = u_i - value;
            if (has_lower && side_of[i] != QP_LOWER && below < -tol) {
                const int first = previous[i] == QP_LOWER;
                if (first > preferred || (first == preferred && below * inv_norm[i] < worst)) {
                    worst = below * inv_norm[i];
                    preferred = first;
                    s_p = below;
                    p = i;
                    side = QP_LOWER;
                }
            }
            if (has_upper && side_of[i] != QP_UPPER && above < -tol) {
                const int first = previous[i] == QP_UPPER;
                if (first > preferred || (first == preferred && above * inv_norm[i] < worst)) {
                    worst = above * inv_norm[i];
                    preferred = first;
                    s_p = above;
                    p = i;
                    side = QP_UPPER;
                }
            }
        }
        if (p < 0) break;
        double u_p = 0.0;
        for (;;) {
            if (++self->iterations > self->max_iter) return QP_ITERATION_LIMIT;
            qp_transform(self, p, side, J, d);
            double d_norm2;
            const double d2 = qp_directions(J, R, d, n, q, z, r, &d_norm2);
            /* partial step: the first active inequality whose multiplier reaches 0 */
            double t1 = INFINITY;
            int l = -1;
            for (int j = 0; j < q; j++)
                if (sides[j] != QP_EQUAL && r[j] > 0.0 && u[j] / r[j] < t1) {
                    t1 = u[j] / r[j];
                    l = j;
                }
            const int dependent = d2 <= dependence2 * d_norm2;
            if (dependent) {
                if (l < 0) return QP_INFEASIBLE;
                /* dual step only (x stays): trade the multiplier of l for p's */
                for (int j = 0; j < q; j++) u[j] -= t1 * r[j];
                u_p += t1;
                q = qp_drop(self, J, R, u, ids, sides, side_of, l, q);
                continue;
            }
            const double t2 = -s_p / d2, t = t2 <= t1 ? t2 : t1;
            for (int k = 0; k < n; k++) x[k] += t * z[k];
            for (int j = 0; j < q; j++) u[j] -= t * r[j];
            u_p += t;
            if (t2 <= t1) { /* full step: p becomes active */
                qp_add(J, R, d, n, q);
                u[q] = u_p;
                ids[q] = p;
                sides[q] = side;
                side_of[p] = side;
                q++;
                break;
            }
            s_p += t * d2;
            q = qp_drop(self, J, R, u, ids, sides, side_of, l, q);
        }
    }
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i])) return QP_NUMERICAL;
    double *out = self->out.p;
    for (int i = 0; i < n; i++) out[i] = x[i];
    self->active = q;
    memcpy(previous, side_of, (size_t)(n + self->rows) * sizeof(int));
    return QP_SOLVED;
}

static PyObject *DenseQP_solve(DenseQP *self, PyObject *const *args, Py_ssize_t nargs) {
    /* solve(equalities) -> status: 1 solved (x in out), -1 infeasible, -2 iteration limit,
     * -3 numerical failure (H not positive definite, NaN); equalities: use the equality
     * rows (the closed chain when hard). */
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "solve: expected 1 argument (equalities)");
        return NULL;
    }
    if (self->work == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "DenseQP: not initialised");
        return NULL;
    }
    const int use = PyObject_IsTrue(args[0]);
    if (use < 0) return NULL;
    return PyLong_FromLong(qp_solve(self, use));
}

static PyObject *DenseQP_get_iterations(DenseQP *self, void *closure) {
    return PyLong_FromLong(self->iterations);
}

static PyObject *DenseQP_get_active(DenseQP *self, void *closure) {
    return PyLong_FromLong(self->active);
}

static PyGetSetDef DenseQP_getset[] = {
    {"iterations", (getter)DenseQP_get_iterations, NULL,
     "steps of the last solve (equality rows added, full, partial and dual steps)", NULL},
    {"active", (getter)DenseQP_get_active, NULL,
     "active constraints at the last solution (equality rows included)", NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyMethodDef DenseQP_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))DenseQP_solve, METH_FASTCALL,
     "solve(equalities) -> status (1 solved, -1 infeasible, -2 iteration limit, -3 numerical)"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject DenseQPType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "qpdual._kernels.DenseQP",
    .tp_basicsize = sizeof(DenseQP),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "A dense QP on fixed buffers; solve() runs the Goldfarb-Idnani dual method.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)DenseQP_init,
    .tp_dealloc = (destructor)DenseQP_dealloc,
    .tp_methods = DenseQP_methods,
    .tp_getset = DenseQP_getset,
};

static PyMethodDef methods[] = {
    {"finite_vector", (PyCFunction)(void (*)(void))k_finite_vector, METH_FASTCALL,
     "finite_vector(v, n) -> bool: v a float64 (n,) array with finite entries"},
    {"dmp_step", (PyCFunction)(void (*)(void))k_dmp_step, METH_FASTCALL,
     "dmp_step(y, yd, ydd, g, g_target, y0, table, s, dt, tau, alpha, beta, alpha_k, alpha_g, "
     "steps_per_unit, s_max, coupling_acc, y_out, yd_out, ydd_out) -> s_next"},
    {"oa_coupling", (PyCFunction)(void (*)(void))k_oa_coupling, METH_FASTCALL,
     "oa_coupling(y, yd, obstacles, active, gamma, beta, out) -> out (eq:oa_main, 3-D)"},
    {"pose_errors", (PyCFunction)(void (*)(void))k_pose_errors, METH_FASTCALL,
     "pose_errors(T_left, T_right, refs, out): left, right and relative error norms"},
    {"placo_targets", (PyCFunction)(void (*)(void))k_placo_targets, METH_FASTCALL,
     "placo_targets(T_left, T_right, refs, consts, out, errors) -> bool: the PlaCo "
     "backend's targets and status norms (False near pi: use the Python path)"},
    {"finite_array", (PyCFunction)(void (*)(void))k_finite_array, METH_FASTCALL,
     "finite_array(a) -> bool: a a float64 1-D or 2-D array with finite entries"},
    {"finite_obstacles", (PyCFunction)(void (*)(void))k_finite_obstacles, METH_FASTCALL,
     "finite_obstacles(rows) -> bool: float64 (m, 4) or (m, 7) rows, finite, radii >= 0"},
    {"add_difference", (PyCFunction)(void (*)(void))k_add_difference, METH_FASTCALL,
     "add_difference(out, a, b, weight) -> None: out += weight (a - b)"},
    {"finite_joint_vectors", (PyCFunction)(void (*)(void))k_finite_joint_vectors, METH_FASTCALL,
     "finite_joint_vectors(q, dq, n) -> bool: both float64 (n,) arrays with finite entries"},
    {"stacked_limits", (PyCFunction)(void (*)(void))k_stacked_limits, METH_FASTCALL,
     "stacked_limits(matrix, lower, upper, speed, inv_dt, two_braking, q, out_lower, out_upper)"},
    {"references", (PyCFunction)(void (*)(void))k_references, METH_FASTCALL,
     "references(grasp, object_position, object_rotation, object_twist, relative_twist, refs, "
     "project, dt)"},
    {NULL, NULL, 0, NULL}};

/* LAYOUTS: {layout: {field: (offset, size)}} from the tables next to the enums. */
static PyObject *layouts_dict(void) {
    static const struct { const char *name; const LayoutField *fields; } all[] = {
        {"consts", consts_layout}, {"references", references_layout}, {"grasp", grasp_layout},
        {"parcel", parcel_layout}, {"placo", placo_layout}, {"joint", joint_layout},
        {"frame", frame_layout}};
    PyObject *out = PyDict_New();
    if (out == NULL) return NULL;
    for (size_t k = 0; k < sizeof(all) / sizeof(all[0]); k++) {
        PyObject *fields = PyDict_New();
        if (fields == NULL || PyDict_SetItemString(out, all[k].name, fields) != 0) {
            Py_XDECREF(fields);
            Py_DECREF(out);
            return NULL;
        }
        Py_DECREF(fields);
        for (const LayoutField *f = all[k].fields; f->name != NULL; f++) {
            PyObject *entry = f->size_of ? Py_BuildValue("(is)", f->offset, f->size_of)
                                         : Py_BuildValue("(ii)", f->offset, f->size);
            if (entry == NULL || PyDict_SetItemString(fields, f->name, entry) != 0) {
                Py_XDECREF(entry);
                Py_DECREF(out);
                return NULL;
            }
            Py_DECREF(entry);
        }
    }
    return out;
}

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels",
                                    "qpdual's per-tick controller arithmetic in C.", -1, methods};

PyMODINIT_FUNC PyInit__kernels(void) {
    if (PyType_Ready(&ComposerType) < 0 || PyType_Ready(&SafetyFilterType) < 0 ||
        PyType_Ready(&ClearanceType) < 0 || PyType_Ready(&SelfCollisionType) < 0 ||
        PyType_Ready(&DenseQPType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    Py_INCREF(&ComposerType);
    Py_INCREF(&SafetyFilterType);
    Py_INCREF(&ClearanceType);
    Py_INCREF(&SelfCollisionType);
    Py_INCREF(&DenseQPType);
    if (PyModule_AddObject(m, "Composer", (PyObject *)&ComposerType) != 0 ||
        PyModule_AddObject(m, "Clearance", (PyObject *)&ClearanceType) != 0 ||
        PyModule_AddObject(m, "SelfCollision", (PyObject *)&SelfCollisionType) != 0 ||
        PyModule_AddObject(m, "SafetyFilter", (PyObject *)&SafetyFilterType) != 0 ||
        PyModule_AddObject(m, "DenseQP", (PyObject *)&DenseQPType) != 0 ||
        PyModule_AddIntConstant(m, "ABI", KERNELS_ABI) != 0 ||
        PyModule_AddIntConstant(m, "MAX_N", MAX_N) != 0 ||
        PyModule_AddObject(m, "LAYOUTS", layouts_dict()) != 0) {
        Py_DECREF(&ComposerType);
        Py_DECREF(&SafetyFilterType);
        Py_DECREF(&ClearanceType);
        Py_DECREF(&SelfCollisionType);
        Py_DECREF(&DenseQPType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
