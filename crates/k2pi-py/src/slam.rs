//! Bindings of `k2pi_core::{correlate, fourier_mellin, ekf}`: scan matching and the
//! trajectory EKF. Argument conversion and error mapping only.

use k2pi_core::Pose2;
use k2pi_core::correlate::{
    CorrelationMode, Correlator, CorrelatorConfig, ImageLayout, RigidMatch, RotationSearch, SearchRegion,
    TranslationMatch, rotate_bilinear,
};
use k2pi_core::ekf::{TrajectoryEkf, UpdateOutcome};
use k2pi_core::fourier_mellin::{FourierMellin, FourierMellinConfig};
use numpy::ndarray::Array2;
use numpy::{Element, IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::errors::IntoPyResult;

/// A C-contiguous 2-D array of `T` named `name`, or a TypeError/ValueError saying what is wrong.
fn array2<'py, T: Element>(obj: &Bound<'py, PyAny>, name: &str, dtype: &str) -> PyResult<PyReadonlyArray2<'py, T>> {
    let Ok(arr) = obj.cast::<PyArray2<T>>() else {
        let got = match obj.cast::<PyArrayDyn<T>>() {
            Ok(a) => format!("a {}-D {dtype} array", a.ndim()),
            Err(_) => match obj.getattr("dtype") {
                Ok(d) => format!("dtype {}", d.str().map(|s| s.to_string()).unwrap_or_default()),
                Err(_) => obj.get_type().name().map(|s| s.to_string()).unwrap_or_default(),
            },
        };
        return Err(PyTypeError::new_err(format!("{name} must be a 2-D {dtype} numpy array, got {got}")));
    };
    let ro = arr.readonly();
    if !ro.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")));
    }
    Ok(ro)
}

fn image_arg<'py>(obj: &Bound<'py, PyAny>, name: &str, h: usize, w: usize) -> PyResult<PyReadonlyArray2<'py, f32>> {
    let a = array2::<f32>(obj, name, "float32")?;
    let s = a.shape();
    if s != [h, w] {
        return Err(PyValueError::new_err(format!("{name} must have shape ({h}, {w}), got {s:?}")));
    }
    Ok(a)
}

fn mat3_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[[f64; 3]; 3]> {
    let a = array2::<f64>(obj, name, "float64")?;
    if a.shape() != [3, 3] {
        return Err(PyValueError::new_err(format!("{name} must have shape (3, 3), got {:?}", a.shape())));
    }
    let v = a.as_array();
    Ok([[v[[0, 0]], v[[0, 1]], v[[0, 2]]], [v[[1, 0]], v[[1, 1]], v[[1, 2]]], [v[[2, 0]], v[[2, 1]], v[[2, 2]]]])
}

fn pose_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Pose2> {
    let v: Vec<f64> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a sequence of 3 floats (x_m, y_m, yaw_rad)")))?;
    if v.len() != 3 {
        return Err(PyValueError::new_err(format!("{name} must have 3 values (x_m, y_m, yaw_rad), got {}", v.len())));
    }
    // Not `Pose2::new`: keep the values as given (the core checks finiteness).
    Ok(Pose2 { x_m: v[0], y_m: v[1], yaw_rad: v[2] })
}

fn mat3_out<'py>(py: Python<'py>, m: &[[f64; 3]; 3]) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(r, c)| m[r][c]).into_pyarray(py)
}

fn parse_mode(mode: &str) -> PyResult<CorrelationMode> {
    match mode {
        "phase" => Ok(CorrelationMode::Phase),
        "cross" => Ok(CorrelationMode::Cross),
        _ => Err(crate::errors::InvalidInputError::new_err(format!("mode must be 'phase' or 'cross', got '{mode}'"))),
    }
}

/// The result of a translation match (pixels; `current(p) ≈ reference(p − (dy, dx))`).
#[pyclass(name = "TranslationMatch", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyTranslationMatch {
    inner: TranslationMatch,
}

#[pymethods]
impl PyTranslationMatch {
    #[getter]
    fn dy_px(&self) -> f64 {
        self.inner.dy_px
    }
    #[getter]
    fn dx_px(&self) -> f64 {
        self.inner.dx_px
    }
    #[getter]
    fn peak(&self) -> f64 {
        self.inner.peak
    }
    #[getter]
    fn psr(&self) -> f64 {
        self.inner.psr
    }
    #[getter]
    fn accepted(&self) -> bool {
        self.inner.accepted
    }
    #[getter]
    fn cross_at_peak(&self) -> f64 {
        self.inner.cross_at_peak
    }
    #[getter]
    fn residual_var(&self) -> f64 {
        self.inner.residual_var
    }
    /// Covariance of (dy_px, dx_px), px².
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let c = self.inner.covariance_px2;
        Array2::from_shape_fn((2, 2), |(r, k)| c[r][k]).into_pyarray(py)
    }
    fn __repr__(&self) -> String {
        let m = &self.inner;
        format!("TranslationMatch(dy_px={:.3}, dx_px={:.3}, psr={:.1}, accepted={})", m.dy_px, m.dx_px, m.psr, m.accepted)
    }
}

/// The result of a rotation + translation match (pixels and radians).
#[pyclass(name = "RigidMatch", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyRigidMatch {
    inner: RigidMatch,
}

#[pymethods]
impl PyRigidMatch {
    #[getter]
    fn theta_rad(&self) -> f64 {
        self.inner.theta_rad
    }
    #[getter]
    fn dy_px(&self) -> f64 {
        self.inner.dy_px
    }
    #[getter]
    fn dx_px(&self) -> f64 {
        self.inner.dx_px
    }
    #[getter]
    fn psr(&self) -> f64 {
        self.inner.psr
    }
    #[getter]
    fn accepted(&self) -> bool {
        self.inner.accepted
    }
    /// Covariance of (theta_rad, dy_px, dx_px).
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat3_out(py, &self.inner.covariance)
    }
    /// `reference_from_current` as ((x_m, y_m, yaw_rad), 3×3 covariance) for map-view images
    /// (columns = frame x, rows = −y, origin at the centre) with square cells.
    #[pyo3(signature = (cell_size_m, layout = "map"))]
    fn reference_from_current<'py>(&self, py: Python<'py>, cell_size_m: f64, layout: &str) -> PyResult<((f64, f64, f64), Bound<'py, PyArray2<f64>>)> {
        let lay = match layout {
            "map" | "world" => ImageLayout::MapView,
            "vehicle" => ImageLayout::VehicleUp,
            _ => return Err(crate::errors::InvalidInputError::new_err(format!("layout must be 'map' or 'vehicle', got '{layout}'"))),
        };
        if !(cell_size_m.is_finite() && cell_size_m > 0.0) {
            return Err(crate::errors::InvalidInputError::new_err(format!("cell_size_m must be > 0, got {cell_size_m}")));
        }
        let (p, c) = self.inner.reference_from_current_in(cell_size_m, lay);
        Ok(((p[0], p[1], p[2]), mat3_out(py, &c)))
    }
    fn __repr__(&self) -> String {
        let m = &self.inner;
        format!(
            "RigidMatch(theta_rad={:.5}, dy_px={:.3}, dx_px={:.3}, psr={:.1}, accepted={})",
            m.theta_rad, m.dy_px, m.dx_px, m.psr, m.accepted
        )
    }
}

fn correlator_config(mode: &str, window: bool, min_psr: f64, covariance_scale: f64, sidelobe_exclusion_px: usize) -> PyResult<CorrelatorConfig> {
    let cfg = CorrelatorConfig { mode: parse_mode(mode)?, window, sidelobe_exclusion_px, min_psr, covariance_scale, ..CorrelatorConfig::default() };
    cfg.validate().py()?;
    Ok(cfg)
}

/// FFT cross/phase correlation against a stored reference whose spectrum is cached.
#[pyclass(name = "Correlator", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyCorrelator {
    inner: Correlator,
}

#[pymethods]
impl PyCorrelator {
    #[new]
    #[pyo3(signature = (height, width, mode = "phase", window = true, min_psr = 25.0, covariance_scale = 10.0, sidelobe_exclusion_px = 5))]
    fn new(height: usize, width: usize, mode: &str, window: bool, min_psr: f64, covariance_scale: f64, sidelobe_exclusion_px: usize) -> PyResult<Self> {
        let cfg = correlator_config(mode, window, min_psr, covariance_scale, sidelobe_exclusion_px)?;
        Ok(Self { inner: Correlator::new(height, width, cfg).py()? })
    }
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.inner.height(), self.inner.width())
    }
    /// Stores `image` (float32 (H, W); NaN = empty cell) as the reference.
    fn set_reference(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<()> {
        let a = image_arg(image, "image", self.inner.height(), self.inner.width())?;
        let s = a.as_slice()?;
        let inner = &mut self.inner;
        py.detach(|| inner.set_reference(s)).py()
    }
    /// Matches `image` against the reference. With `max_shift_px`, only integer shifts within
    /// `±max_shift_px` of `prior_shift_px = (dy, dx)` (default (0, 0)) are searched (faster:
    /// only those surface rows are computed; a true peak outside the box is not seen).
    #[pyo3(name = "match", signature = (image, prior_shift_px = None, max_shift_px = None))]
    fn match_(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>, prior_shift_px: Option<(f64, f64)>, max_shift_px: Option<usize>) -> PyResult<PyTranslationMatch> {
        let a = image_arg(image, "image", self.inner.height(), self.inner.width())?;
        let s = a.as_slice()?;
        let region = match (prior_shift_px, max_shift_px) {
            (_, Some(r)) => {
                let (dy, dx) = prior_shift_px.unwrap_or((0.0, 0.0));
                SearchRegion::Near { dy_px: dy, dx_px: dx, max_shift_px: r }
            }
            (Some(_), None) => {
                return Err(crate::errors::InvalidInputError::new_err("prior_shift_px needs max_shift_px (the half-size of the searched box)"));
            }
            (None, None) => SearchRegion::Full,
        };
        let inner = &mut self.inner;
        Ok(PyTranslationMatch { inner: py.detach(|| inner.match_image_in(s, region)).py()? })
    }
    /// Makes the last matched image the reference (no FFT).
    fn promote_current(&mut self) -> PyResult<()> {
        self.inner.promote_current().py()
    }
    /// The last correlation surface (H, W), unshifted (index [0, 0] = zero shift).
    fn surface<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (h, w) = (self.inner.height(), self.inner.width());
        let a = Array2::from_shape_vec((h, w), self.inner.surface().to_vec())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
}

/// Rotation by brute-force search over candidate angles, then a finer grid and a parabola.
#[pyclass(name = "RotationSearch", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyRotationSearch {
    inner: RotationSearch,
    h: usize,
    w: usize,
}

#[pymethods]
impl PyRotationSearch {
    #[new]
    #[pyo3(signature = (height, width, mode = "phase", window = true, min_psr = 25.0, covariance_scale = 10.0, refine_steps = 2, downsample = 1, refine_window_px = 8, rotation_newton = None, newton_rotation_variance_scale = None, newton_translation_scale = None, subcell_score = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        height: usize,
        width: usize,
        mode: &str,
        window: bool,
        min_psr: f64,
        covariance_scale: f64,
        refine_steps: usize,
        downsample: usize,
        refine_window_px: usize,
        rotation_newton: Option<bool>,
        newton_rotation_variance_scale: Option<f64>,
        newton_translation_scale: Option<f64>,
        subcell_score: bool,
    ) -> PyResult<Self> {
        let cfg = correlator_config(mode, window, min_psr, covariance_scale, 5)?;
        let mut inner = RotationSearch::with_downsample(height, width, cfg, downsample).py()?;
        inner.refine_steps = refine_steps;
        inner.refine_window_px = refine_window_px;
        inner.subcell_score = subcell_score;
        if let Some(on) = rotation_newton {
            inner.rotation_newton = on;
        }
        if newton_rotation_variance_scale.is_some() || newton_translation_scale.is_some() {
            let r = newton_rotation_variance_scale.unwrap_or(inner.newton_rotation_variance_scale);
            let t = newton_translation_scale.unwrap_or(inner.newton_translation_scale);
            inner.set_newton_scales(r, t).py()?;
        }
        Ok(Self { inner, h: height, w: width })
    }
    /// The block-averaging factor of the angle search (1 = full resolution).
    #[getter]
    fn downsample(&self) -> usize {
        self.inner.downsample()
    }
    /// Whether the final joint (θ, t) Newton step at full resolution is made.
    #[getter]
    fn rotation_newton(&self) -> bool {
        self.inner.rotation_newton
    }
    fn set_reference(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<()> {
        let a = image_arg(image, "image", self.h, self.w)?;
        let s = a.as_slice()?;
        let inner = &mut self.inner;
        py.detach(|| inner.set_reference(s)).py()
    }
    /// Best rotation among `candidates_rad` (uniformly spaced), refined.
    #[pyo3(name = "match")]
    fn match_(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>, candidates_rad: Vec<f64>) -> PyResult<PyRigidMatch> {
        let a = image_arg(image, "image", self.h, self.w)?;
        let s = a.as_slice()?;
        let inner = &mut self.inner;
        Ok(PyRigidMatch { inner: py.detach(|| inner.match_image(s, &candidates_rad)).py()? })
    }
}

/// Rotation by Fourier–Mellin (log-polar |FFT|), then translation by phase correlation.
#[pyclass(name = "FourierMellin", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyFourierMellin {
    inner: FourierMellin,
    n: usize,
}

#[pymethods]
impl PyFourierMellin {
    #[new]
    #[pyo3(signature = (size, n_angles = 360, n_radii = None, min_psr = 25.0, covariance_scale = 10.0))]
    fn new(size: usize, n_angles: usize, n_radii: Option<usize>, min_psr: f64, covariance_scale: f64) -> PyResult<Self> {
        let mut cfg = FourierMellinConfig::for_width(size);
        cfg.n_angles = n_angles;
        if let Some(r) = n_radii {
            cfg.n_radii = r;
        }
        cfg.translation = correlator_config("phase", true, min_psr, covariance_scale, 5)?;
        Ok(Self { inner: FourierMellin::new(size, size, cfg).py()?, n: size })
    }
    fn set_reference(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>) -> PyResult<()> {
        let a = image_arg(image, "image", self.n, self.n)?;
        let s = a.as_slice()?;
        let inner = &mut self.inner;
        py.detach(|| inner.set_reference(s)).py()
    }
    #[pyo3(name = "match", signature = (image, prior_theta_rad = 0.0))]
    fn match_(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>, prior_theta_rad: f64) -> PyResult<PyRigidMatch> {
        let a = image_arg(image, "image", self.n, self.n)?;
        let s = a.as_slice()?;
        let inner = &mut self.inner;
        Ok(PyRigidMatch { inner: py.detach(|| inner.match_image(s, prior_theta_rad)).py()? })
    }
}

/// Rotates a float32 image about its centre (content moves by +theta, clockwise on screen);
/// cells from outside are NaN.
#[pyfunction]
fn rotate_image<'py>(py: Python<'py>, image: &Bound<'py, PyAny>, theta_rad: f64) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let a = array2::<f32>(image, "image", "float32")?;
    let (h, w) = (a.shape()[0], a.shape()[1]);
    let s = a.as_slice()?;
    let mut out = vec![0.0f32; h * w];
    rotate_bilinear(s, h, w, theta_rad, &mut out).py()?;
    let arr = Array2::from_shape_vec((h, w), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// What happened to one EKF measurement.
#[pyclass(name = "UpdateOutcome", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyUpdateOutcome {
    inner: UpdateOutcome,
}

#[pymethods]
impl PyUpdateOutcome {
    #[getter]
    fn accepted(&self) -> bool {
        self.inner.accepted
    }
    #[getter]
    fn mahalanobis2(&self) -> f64 {
        self.inner.mahalanobis2
    }
    #[getter]
    fn innovation(&self) -> (f64, f64, f64) {
        let v = self.inner.innovation;
        (v[0], v[1], v[2])
    }
    fn __repr__(&self) -> String {
        format!("UpdateOutcome(accepted={}, mahalanobis2={:.3})", self.inner.accepted, self.inner.mahalanobis2)
    }
}

/// The trajectory-oriented EKF (paper eq. 5): vehicle pose + landmark-frame poses.
#[pyclass(name = "TrajectoryEkf", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyTrajectoryEkf {
    inner: TrajectoryEkf,
}

#[pymethods]
impl PyTrajectoryEkf {
    /// A filter with no frames, the vehicle at `pose` (x_m, y_m, yaw_rad) with 3×3 `covariance`;
    /// with `params` (m ≤ 3 floats) and `params_covariance` ((m, m) float64), the state also
    /// carries m motion-model parameters after the pose (see `predict`).
    #[new]
    #[pyo3(signature = (pose, covariance, params=None, params_covariance=None))]
    fn new(pose: &Bound<'_, PyAny>, covariance: &Bound<'_, PyAny>, params: Option<Vec<f64>>, params_covariance: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let p = pose_arg(pose, "pose")?;
        let c = mat3_arg(covariance, "covariance")?;
        match (params, params_covariance) {
            (None, None) => Ok(Self { inner: TrajectoryEkf::new(p, c).py()? }),
            (Some(a), Some(pc)) => {
                let pc = array2::<f64>(pc, "params_covariance", "float64")?;
                let m = a.len();
                if pc.shape() != [m, m] {
                    return Err(PyValueError::new_err(format!("params_covariance must have shape ({m}, {m}) for {m} params, got {:?}", pc.shape())));
                }
                Ok(Self { inner: TrajectoryEkf::with_params(p, c, &a, pc.as_slice()?).py()? })
            }
            _ => Err(PyValueError::new_err("params and params_covariance go together: give both or neither")),
        }
    }
    /// A filter from a full state (n,) and covariance (n, n), float64, with `num_params`
    /// motion-model parameters after the vehicle pose (n = 3 + num_params + 3k).
    #[staticmethod]
    #[pyo3(signature = (state, covariance, num_params=0))]
    fn from_state(state: &Bound<'_, PyAny>, covariance: &Bound<'_, PyAny>, num_params: usize) -> PyResult<Self> {
        let x: Vec<f64> = match state.cast::<PyArray1<f64>>() {
            Ok(a) => a.readonly().as_slice()?.to_vec(),
            Err(_) => return Err(PyTypeError::new_err("state must be a 1-D float64 numpy array")),
        };
        let p = array2::<f64>(covariance, "covariance", "float64")?;
        let n = x.len();
        if p.shape() != [n, n] {
            return Err(PyValueError::new_err(format!("covariance must have shape ({n}, {n}), got {:?}", p.shape())));
        }
        Ok(Self { inner: TrajectoryEkf::from_state_with_params(&x, p.as_slice()?, num_params).py()? })
    }
    /// Number of motion-model parameters m.
    #[getter]
    fn num_params(&self) -> usize {
        self.inner.num_params()
    }
    /// The parameters' estimate (m,).
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.params().to_vec().into_pyarray(py)
    }
    /// The parameters' covariance (m, m).
    #[getter]
    fn params_covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = self.inner.num_params();
        let a = Array2::from_shape_vec((m, m), self.inner.params_covariance()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    #[getter]
    fn num_frames(&self) -> usize {
        self.inner.num_frames()
    }
    #[getter]
    fn gate_mahalanobis2(&self) -> f64 {
        self.inner.gate_mahalanobis2
    }
    #[setter]
    fn set_gate_mahalanobis2(&mut self, v: f64) -> PyResult<()> {
        if !(v > 0.0) {
            return Err(crate::errors::InvalidInputError::new_err(format!("gate_mahalanobis2 must be > 0, got {v}")));
        }
        self.inner.gate_mahalanobis2 = v;
        Ok(())
    }
    /// A copy of the state vector (n,).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.state().as_slice().to_vec().into_pyarray(py)
    }
    /// A copy of the joint covariance (n, n) (exactly symmetric).
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let n = self.inner.dim();
        let p = self.inner.covariance();
        // Column-major storage of a symmetric matrix is its row-major storage.
        let a = Array2::from_shape_vec((n, n), p.as_slice().to_vec()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }
    #[getter]
    fn vehicle_pose(&self) -> (f64, f64, f64) {
        let p = self.inner.vehicle_pose();
        (p.x_m, p.y_m, p.yaw_rad)
    }
    #[getter]
    fn vehicle_covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat3_out(py, &self.inner.vehicle_covariance())
    }
    fn frame_pose(&self, j: usize) -> PyResult<(f64, f64, f64)> {
        let p = self.inner.frame_pose(j).py()?;
        Ok((p.x_m, p.y_m, p.yaw_rad))
    }
    fn frame_covariance<'py>(&self, py: Python<'py>, j: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(mat3_out(py, &self.inner.frame_covariance(j).py()?))
    }
    /// (`frame_from_vehicle` (x_m, y_m, yaw_rad) of frame `j`, its 3×3 covariance H P Hᵀ over
    /// the joint (vehicle, frame) block): invariant to a rigid motion of the whole estimate.
    fn relative_pose<'py>(&self, py: Python<'py>, j: usize) -> PyResult<((f64, f64, f64), Bound<'py, PyArray2<f64>>)> {
        let (z, s) = self.inner.relative_pose(j).py()?;
        Ok(((z.x_m, z.y_m, z.yaw_rad), mat3_out(py, &s)))
    }
    /// Predict with a vehicle-frame increment (dx_m, dy_m, dyaw_rad) and its 3×3 covariance.
    /// With parameters: the increment is the motion model at the current `params`,
    /// `params_jacobian` ((m, 3) float64) row i its derivative w.r.t. parameter i, and
    /// `params_drift` (m floats ≥ 0) each parameter's random-walk variance over the increment,
    /// and `params_decay` (m floats in [-1, 1], default 1) each parameter's factor: `a·p + w`
    /// (a first-order Gauss–Markov process with `drift = σ²(1 − a²)`).
    #[pyo3(signature = (increment, covariance, params_jacobian=None, params_drift=None, params_decay=None))]
    fn predict(
        &mut self, increment: &Bound<'_, PyAny>, covariance: &Bound<'_, PyAny>, params_jacobian: Option<&Bound<'_, PyAny>>, params_drift: Option<Vec<f64>>,
        params_decay: Option<Vec<f64>>,
    ) -> PyResult<()> {
        let u = pose_arg(increment, "increment")?;
        let q = mat3_arg(covariance, "covariance")?;
        if params_jacobian.is_none() && params_drift.is_none() && params_decay.is_none() {
            return self.inner.predict(u, q).py();
        }
        let m = self.inner.num_params();
        let jac: Vec<[f64; 3]> = match params_jacobian {
            None => vec![[0.0; 3]; m],
            Some(j) => {
                let a = array2::<f64>(j, "params_jacobian", "float64")?;
                if a.shape() != [m, 3] {
                    return Err(PyValueError::new_err(format!("params_jacobian must have shape ({m}, 3) for {m} params, got {:?}", a.shape())));
                }
                let v = a.as_array();
                (0..m).map(|i| [v[[i, 0]], v[[i, 1]], v[[i, 2]]]).collect()
            }
        };
        let drift = params_drift.unwrap_or_else(|| vec![0.0; m]);
        match params_decay {
            None => self.inner.predict_with_params(u, q, &jac, &drift).py(),
            Some(decay) => self.inner.predict_with_param_dynamics(u, q, &jac, &decay, &drift).py(),
        }
    }
    /// Adds a landmark frame at the current pose; returns its index. With
    /// `registration_covariance` (3×3), that covariance is added to the new frame's own block
    /// (the error between the frame pose and its stored scan's registration).
    #[pyo3(signature = (registration_covariance=None))]
    fn augment(&mut self, registration_covariance: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
        match registration_covariance {
            None => Ok(self.inner.augment()),
            Some(c) => {
                let c = mat3_arg(c, "registration_covariance")?;
                self.inner.augment_with(c).py()
            }
        }
    }
    /// Frame `j` becomes a copy of the current vehicle pose (its old content marginalised):
    /// stochastic cloning into a reused slot. The index stays valid.
    fn clone_vehicle_into(&mut self, j: usize) -> PyResult<()> {
        self.inner.clone_vehicle_into(j).py()
    }
    /// Adds a frame whose true pose is a linearised function of existing frames: `frames`
    /// (k,) their indices, `jacobians` (k, 3, 3) float64 ∂f/∂frame, `pose` the estimate,
    /// `noise_covariance` (3×3, PSD, default 0) an independent error of its own. Returns its index.
    #[pyo3(signature = (frames, jacobians, pose, noise_covariance=None))]
    fn augment_combination(&mut self, frames: Vec<usize>, jacobians: &Bound<'_, PyAny>, pose: &Bound<'_, PyAny>, noise_covariance: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
        let a = jacobians
            .extract::<numpy::PyReadonlyArray3<'_, f64>>()
            .map_err(|_| PyValueError::new_err("jacobians must be a float64 array of shape (k, 3, 3)"))?;
        if a.shape() != [frames.len(), 3, 3] {
            return Err(PyValueError::new_err(format!("jacobians must have shape ({}, 3, 3) for {} frames, got {:?}", frames.len(), frames.len(), a.shape())));
        }
        let v = a.as_array();
        let parts: Vec<(usize, [[f64; 3]; 3])> = frames
            .iter()
            .enumerate()
            .map(|(i, &j)| (j, [[v[[i, 0, 0]], v[[i, 0, 1]], v[[i, 0, 2]]], [v[[i, 1, 0]], v[[i, 1, 1]], v[[i, 1, 2]]], [v[[i, 2, 0]], v[[i, 2, 1]], v[[i, 2, 2]]]]))
            .collect();
        let p = pose_arg(pose, "pose")?;
        let q = match noise_covariance {
            None => [[0.0; 3]; 3],
            Some(c) => mat3_arg(c, "noise_covariance")?,
        };
        self.inner.augment_combination(&parts, p, q).py()
    }
    /// The predicted `frame_from_vehicle` of frame `j`.
    fn predicted_measurement(&self, j: usize) -> PyResult<(f64, f64, f64)> {
        let p = self.inner.predicted_measurement(j).py()?;
        Ok((p.x_m, p.y_m, p.yaw_rad))
    }
    /// Update with `z = frame_from_vehicle` (x_m, y_m, yaw_rad) of frame `j` and 3×3 covariance.
    fn update_relative(&mut self, py: Python<'_>, frame: usize, z: &Bound<'_, PyAny>, covariance: &Bound<'_, PyAny>) -> PyResult<PyUpdateOutcome> {
        let zz = pose_arg(z, "z")?;
        let r = mat3_arg(covariance, "covariance")?;
        let inner = &mut self.inner;
        Ok(PyUpdateOutcome { inner: py.detach(|| inner.update_relative(frame, zz, r)).py()? })
    }
    /// Heading observation (yaw CCW from east, rad) with variance (rad²).
    fn update_heading(&mut self, yaw_rad: f64, variance_rad2: f64) -> PyResult<PyUpdateOutcome> {
        Ok(PyUpdateOutcome { inner: self.inner.update_heading(yaw_rad, variance_rad2).py()? })
    }
    /// Full Cholesky check of the joint covariance (O(n³)).
    fn is_positive_definite(&self) -> bool {
        self.inner.is_positive_definite()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTranslationMatch>()?;
    m.add_class::<PyRigidMatch>()?;
    m.add_class::<PyCorrelator>()?;
    m.add_class::<PyRotationSearch>()?;
    m.add_class::<PyFourierMellin>()?;
    m.add_class::<PyUpdateOutcome>()?;
    m.add_class::<PyTrajectoryEkf>()?;
    m.add_function(wrap_pyfunction!(rotate_image, m)?)?;
    Ok(())
}
