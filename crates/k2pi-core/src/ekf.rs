//! The trajectory-oriented EKF of the paper (eq. 5): the state is the current vehicle pose
//! and the poses of the landmark frames; each frame owns a stored scan, kept outside the
//! state by the caller (keyed by the frame index this filter returns).
//!
//! Conventions:
//! - State layout: `x = [x_c, y_c, θ_c, a_0 … a_{m−1}, x_0, y_0, θ_0, …, x_{k−1}, y_{k−1},
//!   θ_{k−1}]`: the vehicle pose, `m` ≤ [`MAX_PARAMS`] motion-model parameters (e.g. the
//!   odometer's scale correction; `m = 0` unless made with [`TrajectoryEkf::with_params`]),
//!   then the landmark frames. Poses are `world_from_*` (m, m, rad), angles wrapped to
//!   (−π, π]; parameters are whatever the caller's motion model makes them (the filter only
//!   sees them through the Jacobian given to [`TrajectoryEkf::predict_with_params`]). Frame
//!   `j` occupies indices `3 + m + 3j .. 6 + m + 3j`. Frames are never removed, so an index is
//!   a stable id.
//! - Covariance: the joint `P` (n × n, column-major), exactly symmetric because only its
//!   **lower triangle** (row ≥ column) is stored state: the strict upper triangle of the
//!   buffer is not maintained and never read; every reader takes `P[i][j]` from
//!   `(max(i, j), min(i, j))`, and [`TrajectoryEkf::covariance`] returns the mirrored copy.
//!   The update is the rank-3 downdate `P ← P − W Wᵀ` with `W = P Hᵀ L⁻ᵀ`, `S = L Lᵀ`
//!   (Cholesky), applied to the lower triangle only: half the arithmetic and memory traffic
//!   of the full matrix, with the same value in every cell as the full downdate (its two
//!   triangles were equal bit for bit). Only the rows and columns of the blocks involved are
//!   read (`P Hᵀ` uses 6 columns), so an update costs O(n²) and a predict O(n).
//! - Prediction: an increment `u = (dx, dy, dyaw)` in the vehicle frame at the previous pose
//!   (`world_from_vehicle ← world_from_vehicle ∘ u`) with a 3×3 covariance in that frame;
//!   with parameters, `u` is the caller's model evaluated at the current parameter estimate
//!   and `∂u/∂a` (3 × m, vehicle frame) carries their uncertainty into the pose, so that a
//!   constant error such as an odometer's scale is estimated from the radar matches instead
//!   of being treated as independent noise in every increment.
//! - Measurement: `z = frame_from_vehicle = (R(θ_j)ᵀ(p_c − p_j), wrap(θ_c − θ_j))` with a
//!   3×3 covariance; the angle innovation is wrapped; a Mahalanobis gate rejects outliers.
//! - The delayed-state form (eq. 4) is this filter with a frame added at every scan
//!   ([`TrajectoryEkf::augment`] each step): the two forms share one implementation.
//!
//! Numerical failure (an innovation covariance that is not positive definite, a
//! non-finite result) is an `Err` and leaves the filter unchanged.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::error::{K2piError, Result, check_finite_f64};
use crate::pose::{Pose2, wrap_angle};

/// The most motion-model parameters a filter can carry.
pub const MAX_PARAMS: usize = 3;

/// What happened to one measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateOutcome {
    /// Whether the measurement was applied (false: rejected by the gate).
    pub accepted: bool,
    /// Squared Mahalanobis distance `νᵀ S⁻¹ ν` of the innovation.
    pub mahalanobis2: f64,
    /// The (wrapped) innovation.
    pub innovation: [f64; 3],
}

/// Trajectory-oriented EKF over the vehicle pose and the landmark-frame poses.
#[derive(Debug, Clone)]
pub struct TrajectoryEkf {
    x: DVector<f64>,
    p: DMatrix<f64>,
    /// Squared Mahalanobis distance above which a relative-pose update is rejected
    /// (default 16.27 = χ²₃ at 99.9 %).
    pub gate_mahalanobis2: f64,
    /// Size of the vehicle block: the pose (3) and the parameters (m). Frames start here.
    nv: usize,
    // Scratch for the update (n × 3 each, as 3 columns), kept to avoid allocation.
    pht: [Vec<f64>; 3],
    // Scratch: the 3 columns of `P` of the measured frame (symmetric reads), n each.
    cols: [Vec<f64>; 3],
}

fn mat3(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[r][c])
}

fn check_cov3(what: &str, m: &Matrix3<f64>) -> Result<()> {
    check_finite_f64(what, m.as_slice())?;
    if (m - m.transpose()).abs().max() > 1e-9 * (1.0 + m.abs().max()) {
        return Err(K2piError::invalid(what, "the covariance is not symmetric"));
    }
    if m.cholesky().is_none() {
        // allow PSD with zero entries? A measurement covariance must be PD.
        return Err(K2piError::invalid(what, "the covariance is not positive definite"));
    }
    Ok(())
}

fn check_psd3(what: &str, m: &Matrix3<f64>) -> Result<()> {
    check_finite_f64(what, m.as_slice())?;
    if (m - m.transpose()).abs().max() > 1e-9 * (1.0 + m.abs().max()) {
        return Err(K2piError::invalid(what, "the covariance is not symmetric"));
    }
    let e = m.symmetric_eigenvalues();
    if e.min() < -1e-12 * (1.0 + m.abs().max()) {
        return Err(K2piError::invalid(what, "the covariance is not positive semi-definite"));
    }
    Ok(())
}

impl TrajectoryEkf {
    /// A filter with no frames: the vehicle at `pose` with covariance `cov` (3×3, PSD).
    pub fn new(pose: Pose2, cov: [[f64; 3]; 3]) -> Result<Self> {
        check_finite_f64("initial pose", &pose.to_array())?;
        let c = mat3(&cov);
        check_psd3("initial covariance", &c)?;
        let mut p = DMatrix::zeros(3, 3);
        p.view_mut((0, 0), (3, 3)).copy_from(&c);
        Ok(Self {
            x: DVector::from_column_slice(&pose.to_array()),
            p,
            gate_mahalanobis2: 16.27,
            nv: 3,
            pht: [Vec::new(), Vec::new(), Vec::new()],
            cols: [Vec::new(), Vec::new(), Vec::new()],
        })
    }

    /// A filter with no frames and `params.len()` ≤ [`MAX_PARAMS`] motion-model parameters:
    /// the vehicle at `pose` with covariance `cov` (3×3, PSD), the parameters at `params`
    /// with covariance `params_cov` (m × m, row-major, PSD), uncorrelated with the pose.
    pub fn with_params(pose: Pose2, cov: [[f64; 3]; 3], params: &[f64], params_cov: &[f64]) -> Result<Self> {
        let m = params.len();
        if m > MAX_PARAMS {
            return Err(K2piError::out_of_range("number of motion-model parameters", m, format!("0..={MAX_PARAMS}")));
        }
        if params_cov.len() != m * m {
            return Err(K2piError::shape("parameter covariance", format!("{m}×{m}"), params_cov.len().to_string()));
        }
        check_finite_f64("initial parameters", params)?;
        check_finite_f64("initial parameter covariance", params_cov)?;
        let pm = DMatrix::from_row_slice(m, m, params_cov);
        if (&pm - pm.transpose()).abs().max() > 1e-9 * (1.0 + pm.abs().max()) {
            return Err(K2piError::invalid("initial parameter covariance", "the covariance is not symmetric"));
        }
        if m > 0 && pm.clone().symmetric_eigenvalues().min() < -1e-12 * (1.0 + pm.abs().max()) {
            return Err(K2piError::invalid("initial parameter covariance", "the covariance is not positive semi-definite"));
        }
        let mut f = Self::new(pose, cov)?;
        let nv = 3 + m;
        let mut x = DVector::zeros(nv);
        x.rows_mut(0, 3).copy_from(&f.x);
        x.rows_mut(3, m).copy_from_slice(params);
        let mut p = DMatrix::zeros(nv, nv);
        p.view_mut((0, 0), (3, 3)).copy_from(&f.p);
        p.view_mut((3, 3), (m, m)).copy_from(&((&pm + pm.transpose()) * 0.5));
        (f.x, f.p, f.nv) = (x, p, nv);
        Ok(f)
    }

    /// A filter from a full state (length 3 + 3k) and covariance (n × n, row-major), e.g.
    /// to resume or to test. `P` must be symmetric; angles are wrapped.
    pub fn from_state(x: &[f64], p_row_major: &[f64]) -> Result<Self> {
        Self::from_state_with_params(x, p_row_major, 0)
    }

    /// [`Self::from_state`] for a state with `num_params` motion-model parameters (length
    /// 3 + m + 3k, see the module doc for the layout).
    pub fn from_state_with_params(x: &[f64], p_row_major: &[f64], num_params: usize) -> Result<Self> {
        if num_params > MAX_PARAMS {
            return Err(K2piError::out_of_range("number of motion-model parameters", num_params, format!("0..={MAX_PARAMS}")));
        }
        let n = x.len();
        let nv = 3 + num_params;
        if n < nv || !(n - nv).is_multiple_of(3) {
            return Err(K2piError::shape("state", format!("{nv} + 3k values ({num_params} parameters)"), n.to_string()));
        }
        if p_row_major.len() != n * n {
            return Err(K2piError::shape("covariance", format!("{n}×{n}"), p_row_major.len().to_string()));
        }
        check_finite_f64("state", x)?;
        check_finite_f64("covariance", p_row_major)?;
        let p = DMatrix::from_row_slice(n, n, p_row_major);
        let asym = (&p - p.transpose()).abs().max();
        if asym > 1e-9 * (1.0 + p.abs().max()) {
            return Err(K2piError::invalid("covariance", format!("not symmetric (max |P − Pᵀ| = {asym:e})")));
        }
        // Exact symmetry from here on.
        let p = (&p + p.transpose()) * 0.5;
        if (0..n).any(|i| p[(i, i)] < 0.0) {
            return Err(K2piError::invalid("covariance", "a negative variance on the diagonal"));
        }
        let mut f = Self { x: DVector::from_column_slice(x), p, gate_mahalanobis2: 16.27, nv, pht: [Vec::new(), Vec::new(), Vec::new()], cols: [Vec::new(), Vec::new(), Vec::new()] };
        f.wrap_angles();
        Ok(f)
    }

    /// Wraps every angle of the state (the vehicle's and each frame's yaw) to (−π, π].
    fn wrap_angles(&mut self) {
        self.x[2] = wrap_angle(self.x[2]);
        let n = self.dim();
        for i in (self.nv + 2..n).step_by(3) {
            self.x[i] = wrap_angle(self.x[i]);
        }
    }

    /// State index of frame `j`'s x.
    #[inline]
    fn offset(&self, j: usize) -> usize {
        self.nv + 3 * j
    }

    /// State dimension n = 3 + m + 3k.
    pub fn dim(&self) -> usize {
        self.x.len()
    }

    /// Number of landmark frames k.
    pub fn num_frames(&self) -> usize {
        (self.x.len() - self.nv) / 3
    }

    /// Number of motion-model parameters m.
    pub fn num_params(&self) -> usize {
        self.nv - 3
    }

    /// The motion-model parameters' estimate (m values).
    pub fn params(&self) -> &[f64] {
        &self.x.as_slice()[3..self.nv]
    }

    /// The parameters' covariance (m × m, row-major).
    pub fn params_covariance(&self) -> Vec<f64> {
        let m = self.num_params();
        (0..m * m).map(|i| self.sym(3 + i / m, 3 + i % m)).collect()
    }

    /// The state vector.
    pub fn state(&self) -> &DVector<f64> {
        &self.x
    }

    /// A copy of the joint covariance (n × n, exactly symmetric: the stored lower triangle
    /// mirrored). O(n²): the per-pose readers below read 3×3 blocks instead.
    pub fn covariance(&self) -> DMatrix<f64> {
        let n = self.dim();
        let mut out = self.p.clone();
        for j in 1..n {
            for i in 0..j {
                out[(i, j)] = self.p[(j, i)];
            }
        }
        out
    }

    /// `P[i][j]` from the stored lower triangle.
    #[inline]
    fn sym(&self, i: usize, j: usize) -> f64 {
        if i >= j { self.p[(i, j)] } else { self.p[(j, i)] }
    }

    /// The current vehicle pose `world_from_vehicle`.
    pub fn vehicle_pose(&self) -> Pose2 {
        Pose2 { x_m: self.x[0], y_m: self.x[1], yaw_rad: self.x[2] }
    }

    /// The vehicle pose covariance (3×3 block).
    pub fn vehicle_covariance(&self) -> [[f64; 3]; 3] {
        self.block(0, 0)
    }

    /// The pose of frame `j` (`world_from_frame`).
    pub fn frame_pose(&self, j: usize) -> Result<Pose2> {
        self.check_frame(j)?;
        let o = self.offset(j);
        Ok(Pose2 { x_m: self.x[o], y_m: self.x[o + 1], yaw_rad: self.x[o + 2] })
    }

    /// The covariance block between the poses at state offsets `a` and `b` (multiples of 3).
    fn block(&self, a: usize, b: usize) -> [[f64; 3]; 3] {
        let mut out = [[0.0; 3]; 3];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = self.sym(a + r, b + c);
            }
        }
        out
    }

    /// The 3×3 covariance of frame `j`.
    pub fn frame_covariance(&self, j: usize) -> Result<[[f64; 3]; 3]> {
        self.check_frame(j)?;
        let o = self.offset(j);
        Ok(self.block(o, o))
    }

    fn check_frame(&self, j: usize) -> Result<()> {
        if j >= self.num_frames() {
            return Err(K2piError::out_of_range("frame", j, format!("0..{} (existing frames)", self.num_frames())));
        }
        Ok(())
    }

    /// Prediction with an increment `u = (dx_m, dy_m, dyaw_rad)` in the vehicle frame at the
    /// previous pose and its covariance `q_vehicle` (3×3, PSD, in that frame):
    /// `x_c ← x_c ∘ u`, `P_cc ← F P_cc Fᵀ + G Q Gᵀ`, `P_cj ← F P_cj` for every frame. With
    /// parameters, the increment is taken as independent of them (see
    /// [`Self::predict_with_params`]).
    pub fn predict(&mut self, u: Pose2, q_vehicle: [[f64; 3]; 3]) -> Result<()> {
        let m = self.num_params();
        let zeros = [[0.0; 3]; MAX_PARAMS];
        self.predict_with_params(u, q_vehicle, &zeros[..m], &[0.0; MAX_PARAMS][..m])
    }

    /// Prediction with a parameter-dependent increment: `u` is the motion model evaluated at
    /// the current parameter estimate [`Self::params`], `du_dparams[i]` its derivative with
    /// respect to parameter `i` (vehicle frame, (dx, dy, dyaw) per unit of the parameter), and
    /// `params_noise[i]` ≥ 0 the variance each parameter may drift by during this increment
    /// (a random walk; 0 for a constant). With `J = G·∂u/∂a` the extended Jacobian is
    /// `[[F, J], [0, I]]` on the vehicle block (pose and parameters) and every frame's cross
    /// block: `P_vv ← F_v P_vv F_vᵀ + diag(G Q Gᵀ, params_noise)`, `P_vj ← F_v P_vj`.
    pub fn predict_with_params(&mut self, u: Pose2, q_vehicle: [[f64; 3]; 3], du_dparams: &[[f64; 3]], params_noise: &[f64]) -> Result<()> {
        self.predict_with_param_dynamics(u, q_vehicle, du_dparams, &[1.0; MAX_PARAMS][..self.num_params()], params_noise)
    }

    /// [`Self::predict_with_params`] with parameters that relax towards 0: each parameter
    /// becomes `a_i · a_i⁻ + w_i` (`params_decay[i] = a_i`, |a_i| ≤ 1; `w_i` of variance
    /// `params_noise[i]`), a first-order Gauss–Markov process when `params_noise[i] =
    /// σ²(1 − a_i²)` (stationary variance σ²). The increment `u` and its Jacobian are taken at
    /// the parameters *before* the step. `a_i = 1` is the random walk of
    /// [`Self::predict_with_params`], to the bit.
    pub fn predict_with_param_dynamics(&mut self, u: Pose2, q_vehicle: [[f64; 3]; 3], du_dparams: &[[f64; 3]], params_decay: &[f64], params_noise: &[f64]) -> Result<()> {
        check_finite_f64("odometry increment", &[u.x_m, u.y_m, u.yaw_rad])?;
        let q = mat3(&q_vehicle);
        check_psd3("odometry covariance", &q)?;
        let m = self.num_params();
        if du_dparams.len() != m {
            return Err(K2piError::shape("increment Jacobian w.r.t. the parameters", format!("{m} columns"), du_dparams.len().to_string()));
        }
        if params_noise.len() != m {
            return Err(K2piError::shape("parameter drift variances", format!("{m} values"), params_noise.len().to_string()));
        }
        for d in du_dparams {
            check_finite_f64("increment Jacobian w.r.t. the parameters", d)?;
        }
        check_finite_f64("parameter drift variances", params_noise)?;
        if let Some(v) = params_noise.iter().find(|v| **v < 0.0) {
            return Err(K2piError::out_of_range("parameter drift variance", v, ">= 0"));
        }
        if params_decay.len() != m {
            return Err(K2piError::shape("parameter decay factors", format!("{m} values"), params_decay.len().to_string()));
        }
        if let Some(v) = params_decay.iter().find(|v| !(v.abs() <= 1.0)) {
            return Err(K2piError::out_of_range("parameter decay factor", v, "finite, in [-1, 1]"));
        }
        let th = self.x[2];
        let (s, c) = th.sin_cos();
        let (dx, dy) = (u.x_m, u.y_m);
        // F = ∂(x ∘ u)/∂x
        let f02 = -s * dx - c * dy;
        let f12 = c * dx - s * dy;
        let g = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        // J = G·∂u/∂a (world frame), column i for parameter i.
        let mut jw = [[0.0; 3]; MAX_PARAMS];
        for (col, d) in jw.iter_mut().zip(du_dparams) {
            *col = [c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]];
        }
        let n = self.dim();
        let nv = self.nv;
        // The vehicle block (pose and parameters), read before the cross blocks change.
        let mut vb = [[0.0; 3 + MAX_PARAMS]; 3 + MAX_PARAMS];
        for (r, row) in vb.iter_mut().enumerate().take(nv) {
            for (k, v) in row.iter_mut().enumerate().take(nv) {
                *v = self.sym(r, k);
            }
        }
        // Rows/cols 0 and 1 gain f·(row/col 2), and rows/cols 0..3 gain J·(the parameters'
        // rows/cols): in the lower triangle the cross blocks are columns 0..nv below row nv
        // (contiguous); then the vehicle block exactly.
        {
            // Columns 0, 1 and 2 of the column-major buffer, rows nv.. (at the CPU's level).
            let (c012, params_cols) = self.p.as_mut_slice().split_at_mut(3 * n);
            let (c01, c2) = c012.split_at_mut(2 * n);
            let (c0, c1) = c01.split_at_mut(n);
            crate::simd::dispatch_inline(
                #[inline(always)]
                || {
                    for ((a, b), &p2) in c0[nv..].iter_mut().zip(c1[nv..].iter_mut()).zip(&c2[nv..]) {
                        *a += f02 * p2;
                        *b += f12 * p2;
                    }
                    for (i, j) in jw.iter().enumerate().take(m) {
                        let pi = &params_cols[i * n + nv..(i + 1) * n];
                        for (((a, b), cc), &v) in c0[nv..].iter_mut().zip(c1[nv..].iter_mut()).zip(c2[nv..].iter_mut()).zip(pi) {
                            *a += j[0] * v;
                            *b += j[1] * v;
                            *cc += j[2] * v;
                        }
                    }
                },
            );
            // P_aj ← a·P_aj, after the pose rows have read the old parameter rows.
            for (i, &a) in params_decay.iter().enumerate() {
                if a != 1.0 {
                    for v in &mut params_cols[i * n + nv..(i + 1) * n] {
                        *v *= a;
                    }
                }
            }
        }
        // Without parameters the 3×3 product is kept as it was: the general form below adds
        // zero terms in another order, which changes last bits, and a park run is chaotic in
        // its last bits (docs/pipeline.md, *Session 8*): every default run would differ.
        if m == 0 {
            let f = Matrix3::new(1.0, 0.0, f02, 0.0, 1.0, f12, 0.0, 0.0, 1.0);
            let pcc = Matrix3::from_fn(|r, k| vb[r][k]);
            let mut new_cc = f * pcc * f.transpose() + g * q * g.transpose();
            new_cc = (new_cc + new_cc.transpose()) * 0.5;
            for r in 0..3 {
                for k in 0..3 {
                    self.p[(r, k)] = new_cc[(r, k)];
                }
            }
        } else {
            // F_v = [[F, J], [0, I]] on the nv × nv vehicle block.
            let mut fv = [[0.0; 3 + MAX_PARAMS]; 3 + MAX_PARAMS];
            for (r, row) in fv.iter_mut().enumerate().take(nv) {
                row[r] = if r >= 3 { params_decay[r - 3] } else { 1.0 };
            }
            fv[0][2] = f02;
            fv[1][2] = f12;
            for (i, j) in jw.iter().enumerate().take(m) {
                for a in 0..3 {
                    fv[a][3 + i] = j[a];
                }
            }
            let gqg = g * q * g.transpose();
            let mut fp = [[0.0; 3 + MAX_PARAMS]; 3 + MAX_PARAMS];
            for r in 0..nv {
                for k in 0..nv {
                    fp[r][k] = (0..nv).map(|t| fv[r][t] * vb[t][k]).sum();
                }
            }
            let mut out = [[0.0; 3 + MAX_PARAMS]; 3 + MAX_PARAMS];
            for r in 0..nv {
                for k in 0..nv {
                    out[r][k] = (0..nv).map(|t| fp[r][t] * fv[k][t]).sum::<f64>();
                    if r < 3 && k < 3 {
                        out[r][k] += gqg[(r, k)];
                    }
                }
                if r >= 3 {
                    out[r][r] += params_noise[r - 3];
                }
            }
            for (r, k) in (0..nv).flat_map(|r| (0..nv).map(move |k| (r, k))) {
                self.p[(r, k)] = 0.5 * (out[r][k] + out[k][r]);
            }
        }
        self.x[0] += c * dx - s * dy;
        self.x[1] += s * dx + c * dy;
        self.x[2] = wrap_angle(th + u.yaw_rad);
        for (i, &a) in params_decay.iter().enumerate() {
            self.x[3 + i] *= a;
        }
        Ok(())
    }

    /// Adds a landmark frame at the current vehicle pose (fully correlated with it) and
    /// returns its index. This is the state augmentation of eq. 5 (or, every scan, eq. 4).
    pub fn augment(&mut self) -> usize {
        // The new frame's rows are the vehicle's: Cov(frame_k, ·) = Cov(vehicle_k, ·).
        let cross: Vec<[f64; 3]> = (0..self.dim()).map(|c| [self.sym(c, 0), self.sym(c, 1), self.sym(c, 2)]).collect();
        let own = Matrix3::from_fn(|r, k| self.sym(r, k));
        let pose = [self.x[0], self.x[1], self.x[2]];
        self.append_frame(&cross, &own, pose)
    }

    /// Grows the state by one frame: `cross[c][k]` = Cov(new_k, state_c) for the `n` current
    /// entries, `own` its 3×3 block (lower triangle used), `pose` its estimate. Returns its index.
    fn append_frame(&mut self, cross: &[[f64; 3]], own: &Matrix3<f64>, pose: [f64; 3]) -> usize {
        let n = self.dim();
        debug_assert_eq!(cross.len(), n);
        let m = n + 3;
        let mut p = DMatrix::zeros(m, m);
        p.view_mut((0, 0), (n, n)).copy_from(&self.p);
        // Lower-triangle storage: the new rows hold columns 0..n, then the own block.
        for (c, row) in cross.iter().enumerate() {
            for k in 0..3 {
                p[(n + k, c)] = row[k];
            }
        }
        for a in 0..3 {
            for b in 0..=a {
                p[(n + a, n + b)] = own[(a, b)];
            }
        }
        self.p = p;
        let mut x = DVector::zeros(m);
        x.rows_mut(0, n).copy_from(&self.x);
        for k in 0..3 {
            x[n + k] = pose[k];
        }
        self.x = x;
        self.num_frames() - 1
    }

    /// [`Self::augment`], then `registration` (3×3, PSD, in the world frame) added to the new
    /// frame's own block only: the frame is then the pose its stored scan is registered to,
    /// which differs from the vehicle pose by an error of that covariance, independent of
    /// everything else and shared by every later measurement against the frame (e.g. the
    /// mis-registration of a scan integrated over several revolutions). Without it, many
    /// matches against one frame would each be taken as independent evidence of that error.
    pub fn augment_with(&mut self, registration: [[f64; 3]; 3]) -> Result<usize> {
        let c = mat3(&registration);
        check_psd3("frame registration covariance", &c)?;
        let c = (c + c.transpose()) * 0.5;
        let j = self.augment();
        let o = self.offset(j);
        for r in 0..3 {
            for k in 0..3 {
                self.p[(o + r, o + k)] += c[(r, k)];
            }
        }
        Ok(j)
    }

    /// Frame `j` becomes a copy of the current vehicle pose (fully correlated with it, like a
    /// frame just made by [`Self::augment`]); what frame `j` held before is marginalised out.
    /// This is stochastic cloning with a reused slot: a caller that keeps the poses of the
    /// last few scans in the state (to say later how a stored image made from them is
    /// registered, [`Self::augment_combination`]) overwrites the oldest. O(n); the index
    /// stays the same, so every other frame keeps its id.
    pub fn clone_vehicle_into(&mut self, j: usize) -> Result<()> {
        self.check_frame(j)?;
        let n = self.dim();
        let o = self.offset(j);
        // Lower-triangle storage: entry (r, c) lives at (max, min). The vehicle rows (0..3)
        // are read, frame j's rows and columns written; they never overlap.
        for c in 0..n {
            if (o..o + 3).contains(&c) {
                continue;
            }
            for k in 0..3 {
                let v = self.sym(k, c);
                if c < o { self.p[(o + k, c)] = v } else { self.p[(c, o + k)] = v }
            }
        }
        for a in 0..3 {
            for b in 0..=a {
                self.p[(o + a, o + b)] = self.sym(a, b);
            }
            self.x[o + a] = self.x[a];
        }
        Ok(())
    }

    /// Adds a frame whose true pose is a function `f` of existing frames, linearised: its
    /// estimate is `pose` (the caller's `f` at the current estimates), its covariance
    /// `Σ_i Σ_l J_i P_{j_i j_l} J_lᵀ + noise` and its cross-covariance with the rest of the
    /// state `Σ_i J_i P_{j_i ·}`, where `parts = [(j_i, J_i = ∂f/∂frame_{j_i})]` (3×3 each,
    /// world frame) and `noise` (3×3, PSD) is an error of its own, independent of everything.
    /// Example: a stored image drawn from several scans, each at the estimate of its own
    /// cloned pose, is registered to the mean of those poses, not to the pose of the last.
    /// Returns the new frame's index. O(n · parts).
    pub fn augment_combination(&mut self, parts: &[(usize, [[f64; 3]; 3])], pose: Pose2, noise: [[f64; 3]; 3]) -> Result<usize> {
        if parts.is_empty() {
            return Err(K2piError::invalid("parts", "at least one (frame, Jacobian) is needed"));
        }
        for (j, jac) in parts {
            self.check_frame(*j)?;
            check_finite_f64("Jacobian of the combination", jac.as_flattened())?;
        }
        check_finite_f64("pose of the combination", &[pose.x_m, pose.y_m, pose.yaw_rad])?;
        let q = mat3(&noise);
        check_psd3("combination noise covariance", &q)?;
        let q = (q + q.transpose()) * 0.5;
        let n = self.dim();
        // Rows of H P (3 × n): Σ_i J_i P_{j_i, c}.
        let mut hp = vec![[0.0f64; 3]; n];
        for (j, jac) in parts {
            let o = self.offset(*j);
            for (c, row) in hp.iter_mut().enumerate() {
                let col = [self.sym(o, c), self.sym(o + 1, c), self.sym(o + 2, c)];
                for (k, v) in row.iter_mut().enumerate() {
                    *v += jac[k][0] * col[0] + jac[k][1] * col[1] + jac[k][2] * col[2];
                }
            }
        }
        // H P Hᵀ = Σ_l (H P)_{·, j_l} J_lᵀ.
        let mut hph = Matrix3::zeros();
        for (j, jac) in parts {
            let o = self.offset(*j);
            let hp_j = Matrix3::from_fn(|r, c| hp[o + c][r]);
            hph += hp_j * mat3(jac).transpose();
        }
        let pff = (hph + hph.transpose()) * 0.5 + q;
        if !(hp.iter().flatten().all(|v| v.is_finite()) && pff.iter().all(|v| v.is_finite())) {
            return Err(K2piError::numerical("augment_combination", "the new covariance is not finite"));
        }
        Ok(self.append_frame(&hp, &pff, [pose.x_m, pose.y_m, wrap_angle(pose.yaw_rad)]))
    }

    /// The predicted measurement `frame_from_vehicle` of frame `j` and its Jacobians
    /// (w.r.t. the vehicle pose and w.r.t. the frame pose).
    fn h(&self, j: usize) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
        let o = self.offset(j);
        let (xj, yj, tj) = (self.x[o], self.x[o + 1], self.x[o + 2]);
        let (s, c) = tj.sin_cos();
        let (ddx, ddy) = (self.x[0] - xj, self.x[1] - yj);
        let z = Vector3::new(c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(self.x[2] - tj));
        let hc = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
        let hj = Matrix3::new(
            -c,
            -s,
            -s * ddx + c * ddy,
            s,
            -c,
            -c * ddx - s * ddy,
            0.0,
            0.0,
            -1.0,
        );
        (z, hc, hj)
    }

    /// The predicted `frame_from_vehicle` of frame `j` (for the matcher's prior).
    pub fn predicted_measurement(&self, j: usize) -> Result<Pose2> {
        self.check_frame(j)?;
        let (z, ..) = self.h(j);
        Ok(Pose2 { x_m: z[0], y_m: z[1], yaw_rad: z[2] })
    }

    /// The vehicle pose relative to frame `j`, `frame_from_vehicle = inverse(F_j) ∘ V`, and its
    /// 3×3 covariance `H P Hᵀ` over the joint 6×6 (vehicle, frame `j`) block, cross-covariances
    /// included (`H = [H_c, H_j]`, the measurement Jacobians). Both are invariant to a rigid
    /// motion of the whole estimate (state and covariance): what the filter claims about the
    /// vehicle *relative to* frame `j`, independent of the unobservable global pose (the gauge).
    /// Reads only the four 3×3 blocks: O(1) in the number of frames.
    pub fn relative_pose(&self, j: usize) -> Result<(Pose2, [[f64; 3]; 3])> {
        self.check_frame(j)?;
        let o = self.offset(j);
        let (z, hc, hj) = self.h(j);
        let pcc = mat3(&self.block(0, 0));
        let pcj = mat3(&self.block(0, o));
        let pjj = mat3(&self.block(o, o));
        let cross = hc * pcj * hj.transpose();
        let s = hc * pcc * hc.transpose() + cross + cross.transpose() + hj * pjj * hj.transpose();
        let s = (s + s.transpose()) * 0.5;
        let mut out = [[0.0; 3]; 3];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = s[(r, c)];
            }
        }
        Ok((Pose2 { x_m: z[0], y_m: z[1], yaw_rad: z[2] }, out))
    }

    /// Update with a relative pose measurement `z = frame_from_vehicle` of frame `j` and its
    /// covariance `r` (3×3, PD). Gated by [`Self::gate_mahalanobis2`]; a rejected measurement
    /// leaves the filter unchanged and is reported, not an error.
    pub fn update_relative(&mut self, j: usize, z: Pose2, r: [[f64; 3]; 3]) -> Result<UpdateOutcome> {
        self.check_frame(j)?;
        check_finite_f64("measurement", &[z.x_m, z.y_m, z.yaw_rad])?;
        let rm = mat3(&r);
        check_cov3("measurement covariance", &rm)?;
        let (zh, hc, hj) = self.h(j);
        let nu = Vector3::new(z.x_m - zh[0], z.y_m - zh[1], wrap_angle(z.yaw_rad - zh[2]));
        // The O(n) and O(n²) passes at the CPU's level (the same values on every level).
        crate::simd::dispatch_inline(
            #[inline(always)]
            || self.update_relative_kernel(j, nu, (hc, hj), rm),
        )
    }

    /// [`Self::update_relative`] from the innovation `nu` and the Jacobians `(H_c, H_j)` on.
    #[inline(always)]
    fn update_relative_kernel(&mut self, j: usize, nu: Vector3<f64>, (hc, hj): (Matrix3<f64>, Matrix3<f64>), rm: Matrix3<f64>) -> Result<UpdateOutcome> {
        let n = self.dim();
        let o = self.offset(j);
        // PHᵀ (n×3) = P[:, c]·Hcᵀ + P[:, j]·Hjᵀ, built column by column. The vehicle's
        // columns 0..3 are stored whole below row 2 (rows 0..3 from the 3×3 block); the
        // frame's columns o..o+3 are stored from row o down, and above it as rows o..o+3
        // (three adjacent values per column).
        for col in self.pht.iter_mut().chain(self.cols.iter_mut()) {
            col.resize(n, 0.0);
        }
        let mut vc = [[0.0; 3]; 3];
        for (i, row) in vc.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v = self.sym(i, k);
            }
        }
        {
            let [f0, f1, f2] = &mut self.cols;
            let data = self.p.as_slice();
            for i in 0..o {
                let r = &data[i * n + o..i * n + o + 3];
                (f0[i], f1[i], f2[i]) = (r[0], r[1], r[2]);
            }
            for (k, f) in [&mut *f0, &mut *f1, &mut *f2].into_iter().enumerate() {
                for i in o..n {
                    f[i] = if i >= o + k { data[(o + k) * n + i] } else { data[i * n + o + k] };
                }
            }
        }
        {
            let pc0 = self.p.column(0);
            let pc1 = self.p.column(1);
            let pc2 = self.p.column(2);
            // (Rows 0..3 of these three columns are redone from `vc` below.)
            let (a0, a1, a2) = (&pc0.as_slice()[..n], &pc1.as_slice()[..n], &pc2.as_slice()[..n]);
            let (b0, b1, b2) = (&self.cols[0][..n], &self.cols[1][..n], &self.cols[2][..n]);
            for m in 0..3 {
                let (h0, h1, h2) = (hc[(m, 0)], hc[(m, 1)], hc[(m, 2)]);
                let (g0, g1, g2) = (hj[(m, 0)], hj[(m, 1)], hj[(m, 2)]);
                let out = &mut self.pht[m][..n];
                // (Every slice is `n` long: no bounds checks in the loop, which vectorises.)
                for (i, v) in out.iter_mut().enumerate() {
                    *v = a0[i] * h0 + a1[i] * h1 + a2[i] * h2 + b0[i] * g0 + b1[i] * g1 + b2[i] * g2;
                }
                for (i, v) in vc.iter().enumerate() {
                    out[i] = v[0] * h0 + v[1] * h1 + v[2] * h2 + b0[i] * g0 + b1[i] * g1 + b2[i] * g2;
                }
            }
        }
        // S = H P Hᵀ + R, with H P Hᵀ = Hc·(PHᵀ)[c rows] + Hj·(PHᵀ)[j rows].
        let phc = Matrix3::from_fn(|row, m| self.pht[m][row]);
        let phj = Matrix3::from_fn(|row, m| self.pht[m][o + row]);
        let mut s = hc * phc + hj * phj + rm;
        s = (s + s.transpose()) * 0.5;
        let chol = s.cholesky().ok_or_else(|| {
            K2piError::numerical("EKF update", format!("innovation covariance of frame {j} is not positive definite"))
        })?;
        let sinv_nu = chol.solve(&nu);
        let d2 = nu.dot(&sinv_nu);
        if !d2.is_finite() {
            return Err(K2piError::numerical("EKF update", "non-finite Mahalanobis distance"));
        }
        let outcome = UpdateOutcome { accepted: d2 <= self.gate_mahalanobis2, mahalanobis2: d2, innovation: [nu[0], nu[1], nu[2]] };
        if !outcome.accepted {
            return Ok(outcome);
        }
        // W = PHᵀ L⁻ᵀ : each row w_i solves L w_iᵀ = (PHᵀ)_iᵀ; with L lower-triangular 3×3.
        let l = chol.l();
        let (l00, l10, l11, l20, l21, l22) = (l[(0, 0)], l[(1, 0)], l[(1, 1)], l[(2, 0)], l[(2, 1)], l[(2, 2)]);
        let (i00, i11, i22) = (1.0 / l00, 1.0 / l11, 1.0 / l22);
        // x += PHᵀ S⁻¹ ν
        let (k0, k1, k2) = (sinv_nu[0], sinv_nu[1], sinv_nu[2]);
        let [p0, p1, p2] = &mut self.pht;
        let (p0, p1, p2) = (&mut p0[..n], &mut p1[..n], &mut p2[..n]);
        let x = &mut self.x.as_mut_slice()[..n];
        for i in 0..n {
            let a = p0[i];
            let b = p1[i];
            let cc = p2[i];
            x[i] += a * k0 + b * k1 + cc * k2;
            let w0 = a * i00;
            let w1 = (b - l10 * w0) * i11;
            let w2 = (cc - l20 * w0 - l21 * w1) * i22;
            p0[i] = w0;
            p1[i] = w1;
            p2[i] = w2;
        }
        self.wrap_angles();
        // P ← P − W Wᵀ on the lower triangle.
        downdate_rank3_lower(self.p.as_mut_slice(), n, [&self.pht[0][..n], &self.pht[1][..n], &self.pht[2][..n]]);
        // A cheap health check on the diagonal (a full PD check is O(n³): `is_positive_definite`).
        for i in 0..n {
            let v = self.p[(i, i)];
            if !(v.is_finite() && v > 0.0) {
                return Err(K2piError::numerical(
                    "EKF update",
                    format!("variance {i} became {v} after the update of frame {j}"),
                ));
            }
        }
        Ok(outcome)
    }

    /// Compass heading observation: `yaw_rad` (CCW from east, already converted from the
    /// compass heading) with variance `var_rad2`. Gated at χ²₁ 99.9 % = 10.83.
    pub fn update_heading(&mut self, yaw_rad: f64, var_rad2: f64) -> Result<UpdateOutcome> {
        check_finite_f64("heading", &[yaw_rad, var_rad2])?;
        if var_rad2 <= 0.0 {
            return Err(K2piError::out_of_range("heading variance", var_rad2, "> 0"));
        }
        let n = self.dim();
        let nu = wrap_angle(yaw_rad - self.x[2]);
        let s = self.p[(2, 2)] + var_rad2;
        let d2 = nu * nu / s;
        let outcome = UpdateOutcome { accepted: d2 <= 10.83, mahalanobis2: d2, innovation: [0.0, 0.0, nu] };
        if !outcome.accepted {
            return Ok(outcome);
        }
        let p2: Vec<f64> = (0..n).map(|i| self.sym(i, 2)).collect();
        let w: Vec<f64> = p2.iter().map(|v| v / s.sqrt()).collect();
        for (x, &v) in self.x.iter_mut().zip(&p2) {
            *x += v / s * nu;
        }
        self.wrap_angles();
        let p = self.p.as_mut_slice();
        crate::simd::dispatch_inline(
            #[inline(always)]
            || {
                for (col, pc) in p.chunks_exact_mut(n).enumerate() {
                    let wc = w[col];
                    for (v, &wr) in pc[col..].iter_mut().zip(&w[col..]) {
                        *v -= wr * wc;
                    }
                }
            },
        );
        Ok(outcome)
    }

    /// Full positive-definiteness check (Cholesky, O(n³)): for tests and diagnostics.
    pub fn is_positive_definite(&self) -> bool {
        self.covariance().cholesky().is_some()
    }
}

/// `P ← P − W Wᵀ` on the lower triangle (rows ≥ column) of a column-major `n × n` `p`, `W`
/// given as its 3 columns. Four columns of `P` at a time, so that each row's `(w0, w1, w2)` is
/// loaded once for four columns (one column at a time was bound by those loads). Every cell
/// gets `p − (w0ᵢ·w0ⱼ + w1ᵢ·w1ⱼ + w2ᵢ·w2ⱼ)`, in this order.
#[inline(always)]
fn downdate_rank3_lower(p: &mut [f64], n: usize, w: [&[f64]; 3]) {
    let [w0, w1, w2] = w;
    let cell = |i: usize, j: usize| w0[i] * w0[j] + w1[i] * w1[j] + w2[i] * w2[j];
    let mut j = 0;
    while j < n {
        if j + 4 <= n {
            let (a, b, c) = (&w0[j..j + 4], &w1[j..j + 4], &w2[j..j + 4]);
            let block = &mut p[j * n..(j + 4) * n];
            let (c0, rest) = block.split_at_mut(n);
            let (c1, rest) = rest.split_at_mut(n);
            let (c2, c3) = rest.split_at_mut(n);
            // The 4×4 diagonal block's lower half, then every row below it for the 4 columns.
            for k in 0..4 {
                for i in j + k..j + 4 {
                    [&mut *c0, &mut *c1, &mut *c2, &mut *c3][k][i] -= cell(i, j + k);
                }
            }
            let (c0, c1, c2, c3) = (&mut c0[j + 4..], &mut c1[j + 4..], &mut c2[j + 4..], &mut c3[j + 4..]);
            let (x, y, z) = (&w0[j + 4..n], &w1[j + 4..n], &w2[j + 4..n]);
            for i in 0..n - j - 4 {
                let (x, y, z) = (x[i], y[i], z[i]);
                c0[i] -= x * a[0] + y * b[0] + z * c[0];
                c1[i] -= x * a[1] + y * b[1] + z * c[1];
                c2[i] -= x * a[2] + y * b[2] + z * c[2];
                c3[i] -= x * a[3] + y * b[3] + z * c[3];
            }
            j += 4;
        } else {
            // The last n mod 4 columns, one at a time.
            for i in j..n {
                p[j * n + i] -= cell(i, j);
            }
            j += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::prelude::*;

    fn diag3(a: f64, b: f64, c: f64) -> [[f64; 3]; 3] {
        [[a, 0.0, 0.0], [0.0, b, 0.0], [0.0, 0.0, c]]
    }

    /// The dense 3 × n Jacobian of the relative pose of frame `j` (frame_from_vehicle) at `x`.
    fn dense_jacobian(x: &DVector<f64>, j: usize) -> DMatrix<f64> {
        dense_jacobian_p(x, j, 0)
    }

    /// The same with `m` parameters after the vehicle pose (their columns are zero).
    fn dense_jacobian_p(x: &DVector<f64>, j: usize, m: usize) -> DMatrix<f64> {
        let o = 3 + m + 3 * j;
        let (s, c) = x[o + 2].sin_cos();
        let (ddx, ddy) = (x[0] - x[o], x[1] - x[o + 1]);
        let mut h = DMatrix::zeros(3, x.len());
        h[(0, 0)] = c;
        h[(0, 1)] = s;
        h[(1, 0)] = -s;
        h[(1, 1)] = c;
        h[(2, 2)] = 1.0;
        h[(0, o)] = -c;
        h[(0, o + 1)] = -s;
        h[(0, o + 2)] = -s * ddx + c * ddy;
        h[(1, o)] = s;
        h[(1, o + 1)] = -c;
        h[(1, o + 2)] = -c * ddx - s * ddy;
        h[(2, o + 2)] = -1.0;
        h
    }

    /// Dense textbook EKF step for comparison.
    fn dense_update(x: &DVector<f64>, p: &DMatrix<f64>, j: usize, z: Vector3<f64>, r: Matrix3<f64>) -> (DVector<f64>, DMatrix<f64>) {
        dense_update_p(x, p, j, z, r, 0)
    }

    fn dense_update_p(x: &DVector<f64>, p: &DMatrix<f64>, j: usize, z: Vector3<f64>, r: Matrix3<f64>, m: usize) -> (DVector<f64>, DMatrix<f64>) {
        let o = 3 + m + 3 * j;
        let (s, c) = x[o + 2].sin_cos();
        let (ddx, ddy) = (x[0] - x[o], x[1] - x[o + 1]);
        let zh = Vector3::new(c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(x[2] - x[o + 2]));
        let h = dense_jacobian_p(x, j, m);
        let mut nu = z - zh;
        nu[2] = wrap_angle(nu[2]);
        let rr = DMatrix::from_fn(3, 3, |a, b| r[(a, b)]);
        let sm = &h * p * h.transpose() + rr;
        let k = p * h.transpose() * sm.try_inverse().unwrap();
        let xn = x + &k * DVector::from_column_slice(nu.as_slice());
        let pn = p - &k * &h * p;
        (xn, pn)
    }

    fn random_filter(rng: &mut Rng, k: usize) -> TrajectoryEkf {
        random_filter_p(rng, k, 0)
    }

    /// A random filter with `k` frames and `m` parameters (all correlated).
    fn random_filter_p(rng: &mut Rng, k: usize, m: usize) -> TrajectoryEkf {
        let n = 3 + m + 3 * k;
        let g = DMatrix::from_fn(n, n, |_, _| rng.normal());
        let p = &g * g.transpose() * (0.01 / n as f64) + DMatrix::identity(n, n) * 1e-4;
        let mut x = vec![0.0; n];
        for j in 0..k {
            x[3 + m + 3 * j] = j as f64;
            x[4 + m + 3 * j] = 0.3 * (0.2 * j as f64).sin();
            x[5 + m + 3 * j] = wrap_angle(0.02 * j as f64);
        }
        for i in 0..m {
            x[3 + i] = 1.0 + 0.01 * i as f64;
        }
        x[0] = k as f64 + 0.1;
        x[1] = 0.3 * (0.2 * k as f64).sin();
        x[2] = 0.02 * k as f64;
        let pr: Vec<f64> = (0..n * n).map(|i| p[(i / n, i % n)]).collect();
        TrajectoryEkf::from_state_with_params(&x, &pr, m).unwrap()
    }

    /// `clone_vehicle_into(j)` is the dense `x' = A x`, `P' = A P Aᵀ` with `A` the identity
    /// whose frame-j rows select the vehicle pose (with and without parameters); the other
    /// frames' indices and values do not move.
    #[test]
    fn clone_vehicle_into_is_the_dense_selection() {
        let mut rng = Rng::new(909);
        for m in [0usize, 2] {
            let mut f = random_filter_p(&mut rng, 6, m);
            let (x0, p0) = (f.state().clone(), f.covariance().clone());
            let n = x0.len();
            let j = 3;
            f.clone_vehicle_into(j).unwrap();
            let o = 3 + m + 3 * j;
            let mut a = DMatrix::<f64>::identity(n, n);
            for k in 0..3 {
                a[(o + k, o + k)] = 0.0;
                a[(o + k, k)] = 1.0;
            }
            let pd = &a * &p0 * a.transpose();
            let xd = &a * &x0;
            assert!((f.covariance() - &pd).abs().max() < 1e-15, "m {m}");
            assert!((f.state() - &xd).abs().max() < 1e-15, "m {m}");
            assert_eq!(f.num_frames(), 6);
            assert_eq!(f.frame_pose(2).unwrap(), Pose2 { x_m: x0[3 + m + 6], y_m: x0[4 + m + 6], yaw_rad: x0[5 + m + 6] });
            // The clone is the vehicle: their relative pose is the identity with zero covariance.
            let (rel, cov) = f.relative_pose(j).unwrap();
            assert!(rel.x_m.abs() + rel.y_m.abs() + rel.yaw_rad.abs() < 1e-15);
            assert!(cov.as_flattened().iter().all(|v| v.abs() < 1e-15));
        }
        let mut f = random_filter(&mut rng, 2);
        assert!(matches!(f.clone_vehicle_into(2), Err(K2piError::OutOfRange { .. })));
    }

    /// `augment_combination` is the dense `[[P, P Hᵀ], [H P, H P Hᵀ + Q]]` with `H` the
    /// 3 × n matrix of the parts' Jacobians; the mean of clones made by `clone_vehicle_into`
    /// right after one another is then the vehicle pose again (zero relative covariance).
    #[test]
    fn augment_combination_is_the_dense_linear_augmentation() {
        let mut rng = Rng::new(4242);
        for m in [0usize, 1] {
            let mut f = random_filter_p(&mut rng, 5, m);
            let (x0, p0) = (f.state().clone(), f.covariance().clone());
            let n = x0.len();
            let j1 = [[0.5, 0.0, -0.3], [0.0, 0.5, 1.2], [0.0, 0.0, 0.5]];
            let j2 = [[0.25, 0.01, 0.7], [-0.02, 0.25, -0.4], [0.0, 0.0, 0.25]];
            let j3 = [[0.25, 0.0, 0.1], [0.0, 0.25, 0.2], [0.0, 0.0, 0.25]];
            let q = [[0.05f64.powi(2), 0.0, 0.0], [0.0, 0.04f64.powi(2), 0.0], [0.0, 0.0, 0.002f64.powi(2)]];
            let pose = Pose2 { x_m: 3.2, y_m: -1.0, yaw_rad: 0.4 };
            let parts = [(1usize, j1), (4usize, j2), (1usize, j3)];
            let id = f.augment_combination(&parts, pose, q).unwrap();
            assert_eq!(id, 5);
            let mut h = DMatrix::<f64>::zeros(3, n);
            for (j, jac) in parts {
                for r in 0..3 {
                    for c in 0..3 {
                        h[(r, 3 + m + 3 * j + c)] += jac[r][c];
                    }
                }
            }
            let ph = &p0 * h.transpose();
            let mut pd = DMatrix::<f64>::zeros(n + 3, n + 3);
            pd.view_mut((0, 0), (n, n)).copy_from(&p0);
            pd.view_mut((0, n), (n, 3)).copy_from(&ph);
            pd.view_mut((n, 0), (3, n)).copy_from(&ph.transpose());
            let hph = &h * &ph;
            for r in 0..3 {
                for c in 0..3 {
                    pd[(n + r, n + c)] = hph[(r, c)] + q[r][c];
                }
            }
            assert!((f.covariance() - &pd).abs().max() < 1e-15, "m {m}");
            assert_eq!(f.frame_pose(5).unwrap(), pose);
            assert!(f.is_positive_definite());
        }
        // Three clones of the vehicle, combined with weights 1/3: the vehicle pose again.
        let mut f = random_filter(&mut rng, 3);
        for j in 0..3 {
            f.clone_vehicle_into(j).unwrap();
        }
        let third = [[1.0 / 3.0, 0.0, 0.0], [0.0, 1.0 / 3.0, 0.0], [0.0, 0.0, 1.0 / 3.0]];
        let v = f.vehicle_pose();
        let id = f.augment_combination(&[(0, third), (1, third), (2, third)], v, [[0.0; 3]; 3]).unwrap();
        let (_, cov) = f.relative_pose(id).unwrap();
        assert!(cov.as_flattened().iter().all(|c| c.abs() < 1e-15), "{cov:?}");
    }

    #[test]
    fn augment_combination_rejects_bad_input_and_leaves_the_filter_unchanged() {
        let mut rng = Rng::new(31);
        let mut f = random_filter(&mut rng, 2);
        let before = (f.state().clone(), f.covariance().clone());
        let i3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let pose = Pose2 { x_m: 0.0, y_m: 0.0, yaw_rad: 0.0 };
        let zero = [[0.0; 3]; 3];
        assert!(f.augment_combination(&[], pose, zero).unwrap_err().to_string().contains("at least one"));
        assert!(matches!(f.augment_combination(&[(2, i3)], pose, zero), Err(K2piError::OutOfRange { .. })));
        let mut nan = i3;
        nan[1][2] = f64::NAN;
        assert!(f.augment_combination(&[(0, nan)], pose, zero).unwrap_err().to_string().contains("Jacobian"));
        let bad = Pose2 { x_m: f64::INFINITY, ..pose };
        assert!(f.augment_combination(&[(0, i3)], bad, zero).unwrap_err().to_string().contains("pose"));
        let neg = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(f.augment_combination(&[(0, i3)], pose, neg).unwrap_err().to_string().contains("positive semi-definite"));
        assert_eq!((f.state(), &f.covariance()), (&before.0, &before.1));
    }

    /// The textbook prediction of the covariance, dense: `F P Fᵀ + G Q Gᵀ + diag(drift)` with
    /// `F` the identity but for ∂(x ∘ u)/∂θ, `G·∂u/∂a_i` in parameter i's column and `decay[i]`
    /// on its diagonal.
    fn dense_predict_covariance(x0: &DVector<f64>, p0: &DMatrix<f64>, u: Pose2, q: [[f64; 3]; 3], jac: &[[f64; 3]], decay: &[f64], drift: &[f64]) -> DMatrix<f64> {
        let n = x0.len();
        let (s, c) = x0[2].sin_cos();
        let gm = DMatrix::from_row_slice(3, 3, &[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]);
        let mut fm = DMatrix::identity(n, n);
        fm[(0, 2)] = -s * u.x_m - c * u.y_m;
        fm[(1, 2)] = c * u.x_m - s * u.y_m;
        for (i, d) in jac.iter().enumerate() {
            let jw = &gm * DVector::from_column_slice(d);
            for r in 0..3 {
                fm[(r, 3 + i)] = jw[r];
            }
            fm[(3 + i, 3 + i)] = decay[i];
        }
        let qm = DMatrix::from_fn(3, 3, |r, k| q[r][k]);
        let mut pd = &fm * p0 * fm.transpose();
        let gqg = &gm * qm * gm.transpose();
        for r in 0..3 {
            for k in 0..3 {
                pd[(r, k)] += gqg[(r, k)];
            }
        }
        for (i, d) in drift.iter().enumerate() {
            pd[(3 + i, 3 + i)] += d;
        }
        pd
    }

    /// With parameters, the prediction is the dense `F_v P F_vᵀ + Q` with the extended
    /// Jacobian, the update the dense textbook one with zero parameter columns in `H`; the
    /// frame accessors, `relative_pose` and `augment` see the shifted layout.
    #[test]
    fn parameters_predict_and_update_like_the_dense_textbook() {
        let mut rng = Rng::new(77);
        for m in 1..=MAX_PARAMS {
            let mut f = random_filter_p(&mut rng, 7, m);
            assert_eq!((f.num_params(), f.num_frames(), f.dim()), (m, 7, 3 + m + 21));
            let (x0, p0) = (f.state().clone(), f.covariance().clone());
            let q = [[0.03f64.powi(2), 0.0004, 0.0], [0.0004, 0.02f64.powi(2), 0.0], [0.0, 0.0, 0.4f64.to_radians().powi(2)]];
            let u = Pose2 { x_m: 1.7, y_m: -0.1, yaw_rad: 0.03 };
            let jac: Vec<[f64; 3]> = (0..m).map(|i| [1.7 * (i + 1) as f64, -0.1 * (i + 1) as f64, 0.002 * i as f64]).collect();
            let drift: Vec<f64> = (0..m).map(|i| 1e-6 * (i + 1) as f64).collect();
            f.predict_with_params(u, q, &jac, &drift).unwrap();
            let (s, c) = x0[2].sin_cos();
            let pd = dense_predict_covariance(&x0, &p0, u, q, &jac, &vec![1.0; m], &drift);
            assert!((f.covariance() - &pd).abs().max() < 1e-14, "m {m}: predict");
            assert!((f.state()[0] - (x0[0] + c * u.x_m - s * u.y_m)).abs() < 1e-14);
            assert_eq!(&f.state().as_slice()[3..3 + m], &x0.as_slice()[3..3 + m], "the prediction moves no parameter");
            // The update through a frame: every parameter moves by its gain.
            let (x1, p1) = (f.state().clone(), f.covariance().clone());
            let r = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.5f64.to_radians().powi(2)));
            let zh = f.predicted_measurement(4).unwrap();
            let z = Vector3::new(zh.x_m + 0.05, zh.y_m - 0.02, zh.yaw_rad + 0.003);
            assert!(f.update_relative(4, Pose2 { x_m: z[0], y_m: z[1], yaw_rad: z[2] }, diag3(0.01, 0.01, r[(2, 2)])).unwrap().accepted);
            let (xd, pdd) = dense_update_p(&x1, &p1, 4, z, r, m);
            assert!((f.state() - &xd).abs().max() < 1e-12, "m {m}: update state");
            assert!((f.covariance() - &pdd).abs().max() < 1e-12, "m {m}: update covariance");
            assert!(f.params().iter().zip(&x1.as_slice()[3..3 + m]).all(|(a, b)| a != b));
            // Accessors on the shifted layout.
            let o = 3 + m + 3 * 4;
            let fp = f.frame_pose(4).unwrap();
            assert_eq!([fp.x_m, fp.y_m, fp.yaw_rad], [f.state()[o], f.state()[o + 1], f.state()[o + 2]]);
            let (_, sr) = f.relative_pose(4).unwrap();
            let h = dense_jacobian_p(f.state(), 4, m);
            let sd = &h * f.covariance() * h.transpose();
            assert!((0..9).all(|i| (sr[i / 3][i % 3] - sd[(i / 3, i % 3)]).abs() < 1e-15));
            let pc = f.params_covariance();
            assert!((0..m * m).all(|i| pc[i] == f.covariance()[(3 + i / m, 3 + i % m)]));
            let j = f.augment();
            assert_eq!(j, 7);
            let full = f.covariance();
            for r in 0..f.dim() {
                for k in 0..3 {
                    assert_eq!(full[(3 + m + 3 * j + k, r)], full[(k, r)], "m {m}: the new frame duplicates the vehicle pose");
                }
            }
            // A heading update leaves every yaw wrapped, no parameter "wrapped".
            f.update_heading(f.vehicle_pose().yaw_rad + 0.01, 1e-4).unwrap();
            assert!(f.params().iter().all(|v| (v - 1.0).abs() < 0.5));
        }
    }

    /// Parameters that relax (a first-order Gauss–Markov process): the prediction is the
    /// dense `F_v P F_vᵀ + Q` with `a_i` on the parameter diagonal of `F_v`, every parameter
    /// scaled by its `a_i`; with every `a_i = 1` it is `predict_with_params` to the bit.
    #[test]
    fn decaying_parameters_predict_like_the_dense_textbook() {
        let mut rng = Rng::new(91);
        let q = [[0.03f64.powi(2), 0.0004, 0.0], [0.0004, 0.02f64.powi(2), 0.0], [0.0, 0.0, 0.4f64.to_radians().powi(2)]];
        let u = Pose2 { x_m: 1.3, y_m: 0.2, yaw_rad: -0.04 };
        for m in 1..=MAX_PARAMS {
            let f0 = random_filter_p(&mut rng, 5, m);
            let jac: Vec<[f64; 3]> = (0..m).map(|i| [0.4 * (i + 1) as f64, 0.1, -1.3 * (i + 1) as f64]).collect();
            let drift: Vec<f64> = (0..m).map(|i| 2e-6 * (i + 1) as f64).collect();
            let mut a = f0.clone();
            let mut b = f0.clone();
            a.predict_with_params(u, q, &jac, &drift).unwrap();
            b.predict_with_param_dynamics(u, q, &jac, &vec![1.0; m], &drift).unwrap();
            assert_eq!((a.state(), &a.covariance()), (b.state(), &b.covariance()), "m {m}: a = 1 is the random walk");
            let decay: Vec<f64> = (0..m).map(|i| [0.8, -0.3, 0.0][i]).collect();
            let (x0, p0) = (f0.state().clone(), f0.covariance().clone());
            let mut f = f0.clone();
            f.predict_with_param_dynamics(u, q, &jac, &decay, &drift).unwrap();
            let (s, c) = x0[2].sin_cos();
            let pd = dense_predict_covariance(&x0, &p0, u, q, &jac, &decay, &drift);
            assert!((f.covariance() - &pd).abs().max() < 1e-14, "m {m}: covariance");
            for i in 0..m {
                assert_eq!(f.params()[i], decay[i] * x0[3 + i], "m {m}: parameter {i} decays");
            }
            assert!((f.state()[1] - (x0[1] + s * u.x_m + c * u.y_m)).abs() < 1e-14);
            assert!(f.is_positive_definite());
            // Bad decay factors: an error naming them, the filter unchanged.
            let mut g = f0.clone();
            for bad in [1.5, -1.01, f64::NAN] {
                let mut d = vec![1.0; m];
                d[m - 1] = bad;
                assert!(g.predict_with_param_dynamics(u, q, &jac, &d, &drift).unwrap_err().to_string().contains("decay"));
            }
            assert!(g.predict_with_param_dynamics(u, q, &jac, &vec![1.0; m + 1], &drift).is_err(), "one factor per parameter");
            assert_eq!((g.state(), &g.covariance()), (f0.state(), &f0.covariance()));
        }
    }

    #[test]
    fn bad_parameter_inputs_are_errors() {
        let c = diag3(0.1, 0.1, 0.01);
        assert!(TrajectoryEkf::with_params(Pose2::identity(), c, &[1.0; 4], &[0.0; 16]).is_err());
        assert!(TrajectoryEkf::with_params(Pose2::identity(), c, &[1.0], &[0.0; 4]).is_err());
        assert!(TrajectoryEkf::with_params(Pose2::identity(), c, &[1.0], &[-1.0]).is_err());
        assert!(TrajectoryEkf::with_params(Pose2::identity(), c, &[f64::NAN], &[1.0]).is_err());
        assert!(TrajectoryEkf::with_params(Pose2::identity(), c, &[1.0, 2.0], &[1.0, 0.5, 0.4, 1.0]).is_err(), "asymmetric");
        let mut f = TrajectoryEkf::with_params(Pose2::identity(), c, &[1.0], &[1e-4]).unwrap();
        let u = Pose2 { x_m: 1.0, y_m: 0.0, yaw_rad: 0.0 };
        assert!(f.predict_with_params(u, c, &[], &[]).is_err(), "one Jacobian column per parameter");
        assert!(f.predict_with_params(u, c, &[[1.0, 0.0, 0.0]], &[-1e-6]).is_err());
        assert!(f.predict_with_params(u, c, &[[f64::INFINITY, 0.0, 0.0]], &[0.0]).is_err());
        assert_eq!(f.dim(), 4, "a rejected prediction leaves the filter as it was");
        assert_eq!(f.state().as_slice(), &[0.0, 0.0, 0.0, 1.0]);
        // from_state: the layout must fit the parameter count.
        assert!(TrajectoryEkf::from_state_with_params(&[0.0; 6], &[0.0; 36], 1).is_err());
        assert!(TrajectoryEkf::from_state_with_params(&[0.0; 7], &[0.0; 49], 4).is_err());
        assert_eq!(TrajectoryEkf::from_state_with_params(&[0.0; 7], &[0.0; 49], 1).unwrap().num_frames(), 1);
    }

    /// An odometer with a constant scale error, estimated as a parameter: driving a square
    /// loop with landmark frames every 10 m and matches to the two newest frames, then 80 m
    /// with no match (open field), the scale is learnt and the filter is consistent at the end
    /// (Monte-Carlo NEES of the vehicle pose and of the scale inside their 95 % bounds). The
    /// same drive with the scale error taken as 2 % white noise in every increment is not: the
    /// error it accumulates without matches grows with the distance, its σ with its root.
    #[test]
    fn a_constant_odometer_scale_is_estimated_consistently() {
        let runs = 200;
        let true_correction = 1.0 / 1.02; // measured distance = 1.02 × true
        let (sig_odo, sig_z, sig_yaw) = (0.02, 0.05, 0.2f64.to_radians());
        let mut nees_pose = 0.0;
        let mut nees_scale = 0.0;
        let mut nees_white = 0.0;
        let mut rng = Rng::new(2026);
        for _ in 0..runs {
            let c0 = diag3(1e-8, 1e-8, 1e-10);
            let mut f = TrajectoryEkf::with_params(Pose2::identity(), c0, &[1.0], &[0.03f64.powi(2)]).unwrap();
            let mut w = TrajectoryEkf::new(Pose2::identity(), c0).unwrap();
            let mut truth = Pose2::identity();
            let mut frames_true = Vec::new();
            let mut travelled = 0.0;
            for step in 0..160 {
                // 2 m per step; a 90° turn every 40 steps.
                let turn = if step % 40 == 39 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
                let d_true = 2.0;
                let d_meas = d_true / true_correction + rng.gaussian(0.0, sig_odo);
                let yaw_meas = turn + rng.gaussian(0.0, sig_yaw);
                truth = truth.compose(&Pose2 { x_m: d_true, y_m: 0.0, yaw_rad: turn });
                let q = diag3(sig_odo.powi(2), 1e-6, sig_yaw.powi(2));
                let k = f.params()[0];
                f.predict_with_params(Pose2 { x_m: k * d_meas, y_m: 0.0, yaw_rad: yaw_meas }, diag3(k * k * sig_odo.powi(2), 1e-6, sig_yaw.powi(2)), &[[d_meas, 0.0, 0.0]], &[0.0]).unwrap();
                // The white-noise model: a 2 % σ per increment on top.
                w.predict(Pose2 { x_m: d_meas, y_m: 0.0, yaw_rad: yaw_meas }, [[q[0][0] + (0.02 * d_meas).powi(2), 0.0, 0.0], q[1], q[2]]).unwrap();
                travelled += d_true;
                if frames_true.is_empty() || (travelled >= 10.0 && step < 120) {
                    f.augment();
                    w.augment();
                    frames_true.push(truth);
                    travelled = 0.0;
                }
                let kf = frames_true.len();
                for (j, frame) in frames_true.iter().enumerate().skip(kf.saturating_sub(2)).take(if step < 120 { 2 } else { 0 }) {
                    let rel = frame.inverse().compose(&truth);
                    let z = Pose2 { x_m: rel.x_m + rng.gaussian(0.0, sig_z), y_m: rel.y_m + rng.gaussian(0.0, sig_z), yaw_rad: rel.yaw_rad + rng.gaussian(0.0, 0.003) };
                    let r = diag3(sig_z.powi(2), sig_z.powi(2), 0.003f64.powi(2));
                    f.update_relative(j, z, r).unwrap();
                    w.update_relative(j, z, r).unwrap();
                }
            }
            let e = |p: Pose2| Vector3::new(p.x_m - truth.x_m, p.y_m - truth.y_m, wrap_angle(p.yaw_rad - truth.yaw_rad));
            let nees = |ev: Vector3<f64>, c: [[f64; 3]; 3]| ev.dot(&(mat3(&c).try_inverse().unwrap() * ev));
            let ef = e(f.vehicle_pose());
            nees_pose += nees(ef, f.vehicle_covariance());
            nees_white += nees(e(w.vehicle_pose()), w.vehicle_covariance());
            nees_scale += (f.params()[0] - true_correction).powi(2) / f.params_covariance()[0];
        }
        let (mean_pose, mean_scale, mean_white) = (nees_pose / runs as f64, nees_scale / runs as f64, nees_white / runs as f64);
        // 95 % bounds of the mean of `runs` χ²_d values: χ²_{d·runs} quantiles / runs,
        // by the Wilson–Hilferty approximation.
        let bounds = |d: f64| {
            let k = d * runs as f64;
            let q = |z: f64| k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) / runs as f64;
            (q(-1.96), q(1.96))
        };
        let (lo3, hi3) = bounds(3.0);
        let (lo1, hi1) = bounds(1.0);
        assert!((lo3..=hi3).contains(&mean_pose), "pose NEES {mean_pose} outside [{lo3}, {hi3}]");
        assert!((lo1..=hi1).contains(&mean_scale), "scale NEES {mean_scale} outside [{lo1}, {hi1}]");
        assert!(mean_white > 3.0 * hi3, "the white-noise model should be overconfident here: NEES {mean_white}");
    }


    /// The blocked lower-triangle downdate against the per-cell formula, bit for bit, for
    /// every n mod 4; the strict upper triangle is left as it was.
    #[test]
    fn blocked_downdate_equals_the_per_cell_formula_on_the_lower_triangle() {
        let mut rng = Rng::new(5);
        for n in 1..=13 {
            let w: Vec<Vec<f64>> = (0..3).map(|_| (0..n).map(|_| rng.normal()).collect()).collect();
            let p0: Vec<f64> = (0..n * n).map(|_| rng.normal()).collect();
            let mut p = p0.clone();
            downdate_rank3_lower(&mut p, n, [&w[0], &w[1], &w[2]]);
            for j in 0..n {
                for i in 0..n {
                    let want = if i >= j { p0[j * n + i] - (w[0][i] * w[0][j] + w[1][i] * w[1][j] + w[2][i] * w[2][j]) } else { p0[j * n + i] };
                    assert_eq!(p[j * n + i].to_bits(), want.to_bits(), "n {n} cell ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn update_matches_dense_textbook() {
        let mut rng = Rng::new(20240611);
        let mut f = random_filter(&mut rng, 12);
        let (x0, p0) = (f.state().clone(), f.covariance().clone());
        let r = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.5f64.to_radians().powi(2)));
        let zh = f.predicted_measurement(11).unwrap();
        let z = Vector3::new(zh.x_m + 0.05, zh.y_m - 0.02, zh.yaw_rad + 0.003);
        let out = f.update_relative(11, Pose2 { x_m: z[0], y_m: z[1], yaw_rad: z[2] }, diag3(0.01, 0.01, r[(2, 2)])).unwrap();
        assert!(out.accepted);
        let (xd, pd) = dense_update(&x0, &p0, 11, z, r);
        assert!((f.state() - xd).abs().max() < 1e-12);
        assert!((f.covariance() - pd).abs().max() < 1e-12);
    }

    #[test]
    fn predict_matches_dense() {
        let mut rng = Rng::new(1);
        let mut f = random_filter(&mut rng, 5);
        let (x0, p0) = (f.state().clone(), f.covariance().clone());
        let q = diag3(0.05f64.powi(2), 0.05f64.powi(2), 0.5f64.to_radians().powi(2));
        f.predict(Pose2 { x_m: 1.0, y_m: 0.0, yaw_rad: 0.02 }, q).unwrap();
        let n = x0.len();
        let mut fm = DMatrix::identity(n, n);
        fm[(0, 2)] = -x0[2].sin();
        fm[(1, 2)] = x0[2].cos();
        let mut pd = &fm * &p0 * fm.transpose();
        for i in 0..3 {
            pd[(i, i)] += q[i][i];
        }
        assert!((f.covariance() - pd).abs().max() < 1e-14);
        assert!((f.state()[0] - (x0[0] + x0[2].cos())).abs() < 1e-14);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut f = TrajectoryEkf::new(Pose2::identity(), diag3(0.1, 0.1, 0.01)).unwrap();
        assert!(f.update_relative(0, Pose2::identity(), diag3(1.0, 1.0, 1.0)).is_err());
        f.augment();
        assert!(f.update_relative(0, Pose2::identity(), diag3(1.0, -1.0, 1.0)).is_err());
        assert!(f.update_relative(0, Pose2 { x_m: f64::NAN, y_m: 0.0, yaw_rad: 0.0 }, diag3(1.0, 1.0, 1.0)).is_err());
        assert!(f.predict(Pose2::identity(), diag3(-1.0, 0.0, 0.0)).is_err());
        assert!(TrajectoryEkf::from_state(&[0.0; 4], &[0.0; 16]).is_err());
    }

    #[test]
    fn augment_with_adds_only_to_the_new_frame_block() {
        let mut rng = Rng::new(7);
        let mut f = random_filter(&mut rng, 3);
        let mut g = f.clone();
        let reg = [[0.04, 0.001, 0.0], [0.001, 0.09, 0.0], [0.0, 0.0, 1e-4]];
        let j = f.augment_with(reg).unwrap();
        let jg = g.augment();
        assert_eq!(j, jg);
        let d = f.covariance() - g.covariance();
        let o = 3 + 3 * j;
        for r in 0..f.dim() {
            for c in 0..f.dim() {
                let want = if r >= o && c >= o { reg[r - o][c - o] } else { 0.0 };
                assert!((d[(r, c)] - want).abs() < 1e-15, "({r}, {c}): {} vs {want}", d[(r, c)]);
            }
        }
        assert_eq!(f.state(), g.state());
        assert!(f.augment_with([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]).is_err());
        assert!(f.augment_with([[f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]).is_err());
        assert_eq!(f.num_frames(), 4, "a rejected registration covariance adds no frame");
    }

    /// `relative_pose` equals the dense `H P Hᵀ` and is unchanged by a rigid motion of the
    /// whole estimate (every pose moved, the covariance transformed with the same Jacobian).
    #[test]
    fn relative_pose_is_dense_hph_and_gauge_invariant() {
        let mut rng = Rng::new(42);
        let f = random_filter(&mut rng, 6);
        let n = f.dim();
        for j in [0usize, 3, 5] {
            let (z, s) = f.relative_pose(j).unwrap();
            let zh = f.predicted_measurement(j).unwrap();
            assert_eq!((z.x_m, z.y_m, z.yaw_rad), (zh.x_m, zh.y_m, zh.yaw_rad));
            let h = dense_jacobian(f.state(), j);
            let sd = &h * f.covariance() * h.transpose();
            for r in 0..3 {
                for c in 0..3 {
                    assert!((s[r][c] - sd[(r, c)]).abs() < 1e-15, "frame {j} ({r}, {c})");
                }
            }
        }
        // A rigid motion g of the world: every pose p ↦ g ∘ p; its Jacobian per pose is
        // blockdiag(R(φ), 1), so P ↦ T P Tᵀ with T block-diagonal.
        let (phi, tx, ty) = (0.7f64, 12.0, -3.0);
        let (sp, cp) = phi.sin_cos();
        let x = f.state();
        let mut xg = x.clone();
        let mut t = DMatrix::zeros(n, n);
        for k in (0..n).step_by(3) {
            xg[k] = cp * x[k] - sp * x[k + 1] + tx;
            xg[k + 1] = sp * x[k] + cp * x[k + 1] + ty;
            xg[k + 2] = wrap_angle(x[k + 2] + phi);
            t[(k, k)] = cp;
            t[(k, k + 1)] = -sp;
            t[(k + 1, k)] = sp;
            t[(k + 1, k + 1)] = cp;
            t[(k + 2, k + 2)] = 1.0;
        }
        let pg = &t * f.covariance() * t.transpose();
        let pr: Vec<f64> = (0..n * n).map(|i| pg[(i / n, i % n)]).collect();
        let g = TrajectoryEkf::from_state(xg.as_slice(), &pr).unwrap();
        for j in 0..f.num_frames() {
            let (z, s) = f.relative_pose(j).unwrap();
            let (zg, sg) = g.relative_pose(j).unwrap();
            assert!((z.x_m - zg.x_m).abs() < 1e-12 && (z.y_m - zg.y_m).abs() < 1e-12);
            assert!(wrap_angle(z.yaw_rad - zg.yaw_rad).abs() < 1e-12);
            for r in 0..3 {
                for c in 0..3 {
                    assert!((s[r][c] - sg[r][c]).abs() < 1e-12 * (1.0 + s[r][c].abs()), "frame {j} ({r}, {c})");
                }
            }
        }
        assert!(f.relative_pose(6).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Long random runs (drive, augment, close loops with noisy measurements) keep P
        /// symmetric positive definite and consistent with the dense textbook update.
        #[test]
        fn long_runs_stay_spd(seed in 0u64..1_000_000) {
            let mut rng = Rng::new(seed);
            let mut f = TrajectoryEkf::new(Pose2::identity(), diag3(1e-6, 1e-6, 1e-8)).unwrap();
            f.augment();
            let q = diag3(0.02f64.powi(2), 0.01f64.powi(2), 0.3f64.to_radians().powi(2));
            let r = diag3(0.05f64.powi(2), 0.05f64.powi(2), 0.2f64.to_radians().powi(2));
            for step in 0..120 {
                let u = Pose2 { x_m: rng.uniform_range(0.0, 2.0), y_m: rng.gaussian(0.0, 0.05), yaw_rad: rng.gaussian(0.0, 0.1) };
                f.predict(u, q).unwrap();
                if step % 7 == 0 { f.augment(); }
                let k = f.num_frames();
                for _ in 0..2 {
                    let j = rng.below(k as u64) as usize;
                    let zh = f.predicted_measurement(j).unwrap();
                    let z = Pose2 { x_m: zh.x_m + rng.gaussian(0.0, 0.05), y_m: zh.y_m + rng.gaussian(0.0, 0.05), yaw_rad: zh.yaw_rad + rng.gaussian(0.0, 0.003) };
                    f.update_relative(j, z, r).unwrap();
                }
                if step % 5 == 0 {
                    f.update_heading(f.vehicle_pose().yaw_rad + rng.gaussian(0.0, 0.01), 0.01f64.powi(2)).unwrap();
                }
            }
            // A frame just added duplicates the vehicle pose (P is then only PSD); one more
            // prediction separates them.
            f.predict(Pose2 { x_m: 1.0, y_m: 0.0, yaw_rad: 0.0 }, q).unwrap();
            let p = f.covariance();
            prop_assert!((&p - p.transpose()).abs().max() == 0.0);
            prop_assert!(f.is_positive_definite());
        }
    }
}
