//! Bindings of `k2pi_core::{scan, polar2cart, dead_reckoning, integrate}`: argument
//! conversion, GIL release around the core call, error mapping. No algorithm here.

use k2pi_core::Pose2;
use k2pi_core::dead_reckoning::{DeadReckoner, DeadReckoningConfig};
use k2pi_core::integrate::{PowerScale, SlidingIntegrator, SpatialIntegrator, equivalent_number_of_looks};
use k2pi_core::dead_reckoning::Matrix3;
use k2pi_core::polar2cart::{CartesianGrid, CartesianPlan, ImageFrame, PolarGeometry};
use k2pi_core::scan::PolarScan;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{Element, IntoPyArray, PyUntypedArrayMethods, PyArray1, PyArray2, PyArray3, PyReadonlyArrayDyn, PyReadwriteArrayDyn};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::errors::IntoPyResult;

/// A numpy array argument of exactly dtype `T`, `ndim` dimensions, C-contiguous.
fn array_arg<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
    ndim: usize,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let arr: PyReadonlyArrayDyn<'py, T> = obj.extract().map_err(|_| {
        let got = obj
            .getattr("dtype")
            .map(|d| format!("dtype {d}"))
            .unwrap_or_else(|_| format!("{}", obj.get_type()));
        PyTypeError::new_err(format!("{name} must be a numpy array of dtype {dtype}, got {got}"))
    })?;
    if arr.ndim() != ndim {
        return Err(PyValueError::new_err(format!(
            "{name} must have {ndim} dimension(s), got shape {:?}",
            arr.shape()
        )));
    }
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be C-contiguous")));
    }
    Ok(arr)
}

fn slice<'a, T: Element>(arr: &'a PyReadonlyArrayDyn<'_, T>, name: &str) -> PyResult<&'a [T]> {
    arr.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name} must be C-contiguous")))
}

/// Poses from a float64 (3,) or (n, 3) array of (x_m, y_m, yaw_rad).
fn poses_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Pose2>> {
    let arr: PyReadonlyArrayDyn<'_, f64> = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!("{name} must be a float64 numpy array of shape (3,) or (n, 3)"))
    })?;
    let shape = arr.shape().to_vec();
    let ok = (shape.len() == 1 && shape[0] == 3) || (shape.len() == 2 && shape[1] == 3);
    if !ok || !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name} must be a C-contiguous float64 array of shape (3,) or (n, 3), got shape {shape:?}"
        )));
    }
    let s = slice(&arr, name)?;
    Ok(s.chunks_exact(3).map(|p| Pose2::new(p[0], p[1], p[2])).collect())
}

fn parse_frame(frame: &str) -> PyResult<ImageFrame> {
    match frame {
        "vehicle" => Ok(ImageFrame::Vehicle),
        "world" => Ok(ImageFrame::World),
        _ => Err(PyValueError::new_err(format!(
            "frame must be 'vehicle' (radar referenced) or 'world' (north oriented), got '{frame}'"
        ))),
    }
}

fn frame_name(frame: ImageFrame) -> &'static str {
    match frame {
        ImageFrame::Vehicle => "vehicle",
        ImageFrame::World => "world",
    }
}

/// Validates a polar scan's arrays (raises naming the problem); used by `k2pi.PolarScan`.
#[pyfunction]
fn check_polar_scan(
    t_s: &Bound<'_, PyAny>,
    azimuth_rad: &Bound<'_, PyAny>,
    range_m: &Bound<'_, PyAny>,
    power: &Bound<'_, PyAny>,
) -> PyResult<()> {
    let t = array_arg::<f64>(t_s, "t_s", "float64", 1)?;
    let az = array_arg::<f64>(azimuth_rad, "azimuth_rad", "float64", 1)?;
    let r = array_arg::<f64>(range_m, "range_m", "float64", 1)?;
    let p = array_arg::<f32>(power, "power", "float32", 2)?;
    let (na, nb) = (p.shape()[0], p.shape()[1]);
    if na != az.len() || nb != r.len() {
        return Err(PyValueError::new_err(format!(
            "power: expected shape ({}, {}) = (len(azimuth_rad), len(range_m)), got ({na}, {nb})",
            az.len(),
            r.len()
        )));
    }
    PolarScan::new(
        slice(&t, "t_s")?.to_vec(),
        slice(&az, "azimuth_rad")?.to_vec(),
        slice(&r, "range_m")?,
        slice(&p, "power")?.to_vec(),
    )
    .py()?;
    Ok(())
}

/// ENL = mean² / variance of the finite values (linear power).
#[pyfunction]
fn equivalent_number_of_looks_py(linear_power: &Bound<'_, PyAny>) -> PyResult<f64> {
    let arr: PyReadonlyArrayDyn<'_, f32> = linear_power
        .extract()
        .map_err(|_| PyTypeError::new_err("linear_power must be a float32 numpy array"))?;
    let v: Vec<f32> = arr.as_array().iter().copied().collect();
    equivalent_number_of_looks(&v).py()
}

#[allow(clippy::too_many_arguments)]
fn build_plan(
    py: Python<'_>,
    range_m: &Bound<'_, PyAny>,
    azimuth_rad: &Bound<'_, PyAny>,
    grid: CartesianGrid,
    frame_from_radar: Option<&Bound<'_, PyAny>>,
    gate_min_m: Option<f64>,
    gate_max_m: Option<f64>,
    max_azimuth_gap_rad: Option<f64>,
    fill: f32,
) -> PyResult<CartesianPlan> {
    let r = array_arg::<f64>(range_m, "range_m", "float64", 1)?;
    let az = array_arg::<f64>(azimuth_rad, "azimuth_rad", "float64", 1)?;
    let poses = match frame_from_radar {
        Some(p) => poses_arg(p, "frame_from_radar")?,
        None => vec![Pose2::identity()],
    };
    let mut geo = PolarGeometry::new(slice(&r, "range_m")?, slice(&az, "azimuth_rad")?).py()?;
    geo.gate_min_m = gate_min_m;
    geo.gate_max_m = gate_max_m;
    geo.max_azimuth_gap_rad = max_azimuth_gap_rad;
    let plan = py.detach(|| CartesianPlan::new(&geo, &grid, &poses)).py()?;
    Ok(plan.with_fill(fill))
}

/// Polar → Cartesian lookup table, built once per geometry (see `docs/imaging.md`).
#[pyclass(name = "CartesianPlan", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyCartesianPlan {
    inner: CartesianPlan,
}

#[pymethods]
impl PyCartesianPlan {
    #[new]
    #[pyo3(signature = (range_m, azimuth_rad, width, cell_m, *, height = None, frame = "vehicle",
        centre_x_m = 0.0, centre_y_m = 0.0, frame_from_radar = None, gate_min_m = None,
        gate_max_m = None, max_azimuth_gap_rad = None, fill = f32::NAN))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        range_m: &Bound<'_, PyAny>,
        azimuth_rad: &Bound<'_, PyAny>,
        width: usize,
        cell_m: f64,
        height: Option<usize>,
        frame: &str,
        centre_x_m: f64,
        centre_y_m: f64,
        frame_from_radar: Option<&Bound<'_, PyAny>>,
        gate_min_m: Option<f64>,
        gate_max_m: Option<f64>,
        max_azimuth_gap_rad: Option<f64>,
        fill: f32,
    ) -> PyResult<Self> {
        let grid = CartesianGrid {
            width,
            height: height.unwrap_or(width),
            cell_m,
            centre_x_m,
            centre_y_m,
            frame: parse_frame(frame)?,
        };
        let inner = build_plan(
            py,
            range_m,
            azimuth_rad,
            grid,
            frame_from_radar,
            gate_min_m,
            gate_max_m,
            max_azimuth_gap_rad,
            fill,
        )?;
        Ok(Self { inner })
    }

    /// Resamples `power` float32 (azimuths, bins) into a float32 (height, width) image
    /// (empty cells = `fill`). With `out` (float32 (height, width), C-contiguous) nothing is
    /// allocated and `out` is returned.
    #[pyo3(signature = (power, out = None))]
    fn apply<'py>(
        &self,
        py: Python<'py>,
        power: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = array_arg::<f32>(power, "power", "float32", 2)?;
        let (n, bins) = self.inner.polar_shape();
        if p.shape() != [n, bins] {
            return Err(PyValueError::new_err(format!(
                "power: expected shape ({n}, {bins}) as planned, got {:?}",
                p.shape()
            )));
        }
        let ps = slice(&p, "power")?;
        let g = self.inner.grid();
        match out {
            Some(o) => {
                let mut arr: PyReadwriteArrayDyn<'py, f32> = o
                    .extract()
                    .map_err(|_| PyTypeError::new_err("out must be a writable float32 numpy array"))?;
                if arr.shape() != [g.height, g.width] || !arr.is_c_contiguous() {
                    return Err(PyValueError::new_err(format!(
                        "out must be C-contiguous of shape ({}, {}), got {:?}",
                        g.height,
                        g.width,
                        arr.shape()
                    )));
                }
                let os = arr
                    .as_slice_mut()
                    .map_err(|_| PyValueError::new_err("out must be C-contiguous"))?;
                py.detach(|| self.inner.apply(ps, os)).py()?;
                Ok(o.clone())
            }
            None => {
                let mut img = vec![0.0f32; g.cells()];
                py.detach(|| self.inner.apply(ps, &mut img)).py()?;
                let a = Array2::from_shape_vec((g.height, g.width), img)
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                Ok(a.into_pyarray(py).into_any())
            }
        }
    }

    /// bool (height, width): the cells that receive data.
    fn valid_mask<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let g = self.inner.grid();
        let a = Array2::from_shape_vec((g.height, g.width), self.inner.valid_mask())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(a.into_pyarray(py))
    }

    /// Fractional (row, column) of points (x_m, y_m) of the grid's frame.
    fn cell_of(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        self.inner.grid().cell_of(x_m, y_m)
    }

    #[getter]
    fn width(&self) -> usize {
        self.inner.grid().width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.grid().height
    }
    #[getter]
    fn cell_m(&self) -> f64 {
        self.inner.grid().cell_m
    }
    #[getter]
    fn centre_m(&self) -> (f64, f64) {
        (self.inner.grid().centre_x_m, self.inner.grid().centre_y_m)
    }
    #[getter]
    fn frame(&self) -> &'static str {
        frame_name(self.inner.grid().frame)
    }
    /// (azimuths, bins) of the polar input.
    #[getter]
    fn polar_shape(&self) -> (usize, usize) {
        self.inner.polar_shape()
    }
    #[getter]
    fn valid_cells(&self) -> usize {
        self.inner.valid_cells()
    }
    /// True if the plan uses the mirror-symmetric quarter table (centred grid of even size at
    /// rest, evenly spaced azimuths symmetric about the image axes); the image is the same.
    #[getter]
    fn symmetric(&self) -> bool {
        self.inner.is_symmetric()
    }
    #[getter]
    fn fill(&self) -> f32 {
        self.inner.fill()
    }

    fn __repr__(&self) -> String {
        let g = self.inner.grid();
        let (n, b) = self.inner.polar_shape();
        format!(
            "CartesianPlan(polar=({n}, {b}), grid={}x{} of {} m, frame='{}')",
            g.height,
            g.width,
            g.cell_m,
            frame_name(g.frame)
        )
    }
}

/// Odometer + compass → poses with covariance (see `docs/imaging.md`).
#[pyclass(name = "DeadReckoner", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyDeadReckoner {
    inner: DeadReckoner,
}

fn cov_array(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 3 + c] = m[(r, c)];
        }
    }
    out
}

#[pymethods]
impl PyDeadReckoner {
    #[new]
    #[pyo3(signature = (t0_s = 0.0, initial_pose = None, initial_covariance = None, *,
        odometer_scale = 1.0, odometer_noise_frac = 0.01, odometer_noise_m = 0.002,
        compass_noise_rad = 1f64.to_radians(), compass_bias_rad = 0.0,
        compass_bias_std_rad = 1f64.to_radians()))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        t0_s: f64,
        initial_pose: Option<(f64, f64, f64)>,
        initial_covariance: Option<&Bound<'_, PyAny>>,
        odometer_scale: f64,
        odometer_noise_frac: f64,
        odometer_noise_m: f64,
        compass_noise_rad: f64,
        compass_bias_rad: f64,
        compass_bias_std_rad: f64,
    ) -> PyResult<Self> {
        let cfg = DeadReckoningConfig {
            odometer_scale,
            odometer_noise_frac,
            odometer_noise_m,
            compass_noise_rad,
            compass_bias_rad,
            compass_bias_std_rad,
        };
        let (x, y, yaw) = initial_pose.unwrap_or((0.0, 0.0, 0.0));
        let cov = match initial_covariance {
            None => Matrix3::zeros(),
            Some(obj) => {
                let a = array_arg::<f64>(obj, "initial_covariance", "float64", 2)?;
                if a.shape() != [3, 3] {
                    return Err(PyValueError::new_err(format!(
                        "initial_covariance must have shape (3, 3), got {:?}",
                        a.shape()
                    )));
                }
                Matrix3::from_row_slice(slice(&a, "initial_covariance")?)
            }
        };
        let inner = DeadReckoner::new(cfg, t0_s, Pose2::new(x, y, yaw), cov).py()?;
        Ok(Self { inner })
    }

    /// One odometer message: distance travelled since the previous one (m).
    fn push_odometer(&mut self, t_s: f64, distance_m: f64) -> PyResult<()> {
        self.inner.push_odometer(t_s, distance_m).py()
    }

    /// One compass message: heading clockwise from north (rad).
    fn push_compass(&mut self, t_s: f64, heading_rad: f64) -> PyResult<()> {
        self.inner.push_compass(t_s, heading_rad).py()
    }

    /// Feeds whole streams (float64 1-D arrays), merged by time.
    fn push_streams(
        &mut self,
        odometer_t_s: &Bound<'_, PyAny>,
        odometer_distance_m: &Bound<'_, PyAny>,
        compass_t_s: &Bound<'_, PyAny>,
        compass_heading_rad: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let ot = array_arg::<f64>(odometer_t_s, "odometer_t_s", "float64", 1)?;
        let od = array_arg::<f64>(odometer_distance_m, "odometer_distance_m", "float64", 1)?;
        let ct = array_arg::<f64>(compass_t_s, "compass_t_s", "float64", 1)?;
        let ch = array_arg::<f64>(compass_heading_rad, "compass_heading_rad", "float64", 1)?;
        if ot.len() != od.len() || ct.len() != ch.len() {
            return Err(PyValueError::new_err(
                "odometer_t_s/odometer_distance_m and compass_t_s/compass_heading_rad must have equal lengths",
            ));
        }
        let odo: Vec<(f64, f64)> = slice(&ot, "odometer_t_s")?
            .iter()
            .copied()
            .zip(slice(&od, "odometer_distance_m")?.iter().copied())
            .collect();
        let comp: Vec<(f64, f64)> = slice(&ct, "compass_t_s")?
            .iter()
            .copied()
            .zip(slice(&ch, "compass_heading_rad")?.iter().copied())
            .collect();
        self.inner.push_streams(&odo, &comp).py()
    }

    /// (pose float64 (3,) = (x_m, y_m, yaw_rad), covariance float64 (3, 3)) at `t_s`.
    fn pose_at<'py>(
        &self,
        py: Python<'py>,
        t_s: f64,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)> {
        let p = self.inner.pose_at(t_s).py()?;
        let cov = Array2::from_shape_vec((3, 3), cov_array(&p.covariance).to_vec())
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((Array1::from(p.pose.to_array().to_vec()).into_pyarray(py), cov.into_pyarray(py)))
    }

    /// (poses float64 (n, 3), covariances float64 (n, 3, 3)) at each time of `t_s`.
    fn poses_at<'py>(
        &self,
        py: Python<'py>,
        t_s: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
        let t = array_arg::<f64>(t_s, "t_s", "float64", 1)?;
        let ps = self.inner.poses_at(slice(&t, "t_s")?).py()?;
        history_arrays(py, &ps).map(|(_, p, c)| (p, c))
    }

    /// (t_s (k,), poses (k, 3), covariances (k, 3, 3)): one record per sensor message.
    fn history<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
        history_arrays(py, self.inner.history())
    }

    /// Drops the history no query at or after `t_s` can need (bounded memory on long runs);
    /// `pose_at(t)` is unchanged for `t >= t_s`. Returns the number of records dropped.
    fn forget_before(&mut self, t_s: f64) -> PyResult<usize> {
        self.inner.forget_before(t_s).py()
    }

    /// The recorded span (first t_s, last t_s).
    #[getter]
    fn span_s(&self) -> (f64, f64) {
        self.inner.span_s()
    }

    /// The odometry increments applied: (t_s, distance_m, variance_m2, yaw_rad) arrays.
    #[allow(clippy::type_complexity)]
    fn increments<'py>(
        &self,
        py: Python<'py>,
    ) -> (
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<f64>>,
    ) {
        let inc = self.inner.increments();
        let col = |f: fn(&k2pi_core::dead_reckoning::OdometryIncrement) -> f64| {
            PyArray1::from_vec(py, inc.iter().map(f).collect())
        };
        (
            col(|i| i.t_s),
            col(|i| i.distance_m),
            col(|i| i.variance_m2),
            col(|i| i.yaw_rad),
        )
    }
}

#[allow(clippy::type_complexity)]
fn history_arrays<'py>(
    py: Python<'py>,
    h: &[k2pi_core::dead_reckoning::ReckonedPose],
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
    let n = h.len();
    let t: Vec<f64> = h.iter().map(|p| p.t_s).collect();
    let poses: Vec<f64> = h.iter().flat_map(|p| p.pose.to_array()).collect();
    let covs: Vec<f64> = h.iter().flat_map(|p| cov_array(&p.covariance)).collect();
    let e = |e: numpy::ndarray::ShapeError| PyValueError::new_err(e.to_string());
    Ok((
        PyArray1::from_vec(py, t),
        Array2::from_shape_vec((n, 3), poses).map_err(e)?.into_pyarray(py),
        Array3::from_shape_vec((n, 3, 3), covs).map_err(e)?.into_pyarray(py),
    ))
}

/// Averages scans in linear power on a fixed world grid, with per-cell counts.
#[pyclass(name = "SpatialIntegrator", module = "k2pi._core")]
#[derive(Debug)]
pub struct PySpatialIntegrator {
    inner: SpatialIntegrator,
}

#[pymethods]
impl PySpatialIntegrator {
    #[new]
    #[pyo3(signature = (width, cell_m, *, height = None, centre_x_m = 0.0, centre_y_m = 0.0))]
    fn new(width: usize, cell_m: f64, height: Option<usize>, centre_x_m: f64, centre_y_m: f64) -> PyResult<Self> {
        let grid = CartesianGrid {
            width,
            height: height.unwrap_or(width),
            cell_m,
            centre_x_m,
            centre_y_m,
            frame: ImageFrame::World,
        };
        Ok(Self {
            inner: SpatialIntegrator::new(grid).py()?,
        })
    }

    /// A plan on this integrator's grid: `world_from_radar` float64 (3,) or (azimuths, 3).
    #[pyo3(signature = (range_m, azimuth_rad, world_from_radar, *, gate_min_m = None,
        gate_max_m = None, max_azimuth_gap_rad = None))]
    #[allow(clippy::too_many_arguments)]
    fn plan(
        &self,
        py: Python<'_>,
        range_m: &Bound<'_, PyAny>,
        azimuth_rad: &Bound<'_, PyAny>,
        world_from_radar: &Bound<'_, PyAny>,
        gate_min_m: Option<f64>,
        gate_max_m: Option<f64>,
        max_azimuth_gap_rad: Option<f64>,
    ) -> PyResult<PyCartesianPlan> {
        let inner = build_plan(
            py,
            range_m,
            azimuth_rad,
            *self.inner.grid(),
            Some(world_from_radar),
            gate_min_m,
            gate_max_m,
            max_azimuth_gap_rad,
            f32::NAN,
        )?;
        Ok(PyCartesianPlan { inner })
    }

    /// Adds a scan resampled by `plan` (built on this grid). `scale`: "db" (values in dB ×
    /// `db_per_unit`) or "linear".
    #[pyo3(signature = (plan, power, *, scale = "db", db_per_unit = 1.0))]
    fn add(
        &mut self,
        py: Python<'_>,
        plan: &PyCartesianPlan,
        power: &Bound<'_, PyAny>,
        scale: &str,
        db_per_unit: f64,
    ) -> PyResult<()> {
        let p = array_arg::<f32>(power, "power", "float32", 2)?;
        let ps = slice(&p, "power")?;
        let scale = match scale {
            "db" => PowerScale::Log { db_per_unit },
            "linear" => PowerScale::Linear,
            _ => {
                return Err(PyValueError::new_err(format!(
                    "scale must be 'db' or 'linear', got '{scale}'"
                )));
            }
        };
        let inner = &mut self.inner;
        let plan = &plan.inner;
        py.detach(|| inner.add(plan, ps, scale)).py()
    }

    /// Mean linear power, float32 (height, width); NaN where no scan reached.
    fn mean_linear<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let g = *self.inner.grid();
        let mut out = vec![0.0f32; g.cells()];
        self.inner.mean_linear_into(&mut out).py()?;
        Ok(Array2::from_shape_vec((g.height, g.width), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    /// Mean power in dB, float32 (height, width); NaN where no scan reached.
    fn mean_db<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let g = *self.inner.grid();
        let mut out = vec![0.0f32; g.cells()];
        self.inner.mean_db_into(&mut out).py()?;
        Ok(Array2::from_shape_vec((g.height, g.width), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    /// uint32 (height, width): how many scans reached each cell.
    fn counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<u32>>> {
        let g = *self.inner.grid();
        Ok(Array2::from_shape_vec((g.height, g.width), self.inner.counts().to_vec())
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Fractional (row, column) of a world point.
    fn cell_of(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        self.inner.grid().cell_of(x_m, y_m)
    }

    #[getter]
    fn scans(&self) -> usize {
        self.inner.scans()
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.grid().width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.grid().height
    }
    #[getter]
    fn cell_m(&self) -> f64 {
        self.inner.grid().cell_m
    }
    #[getter]
    fn centre_m(&self) -> (f64, f64) {
        (self.inner.grid().centre_x_m, self.inner.grid().centre_y_m)
    }
}

fn parse_scale(scale: &str, db_per_unit: f64) -> PyResult<PowerScale> {
    match scale {
        "db" => Ok(PowerScale::Log { db_per_unit }),
        "linear" => Ok(PowerScale::Linear),
        _ => Err(PyValueError::new_err(format!("scale must be 'db' or 'linear', got '{scale}'"))),
    }
}

/// The mean of the last `window` scans on a fixed world grid, updated scan by scan (one
/// scan in, the oldest out; exact: no running subtraction). See `docs/imaging.md`.
#[pyclass(name = "SlidingIntegrator", module = "k2pi._core")]
#[derive(Debug)]
pub struct PySlidingIntegrator {
    inner: SlidingIntegrator,
}

#[pymethods]
impl PySlidingIntegrator {
    #[new]
    #[pyo3(signature = (width, cell_m, *, window = 10, height = None, centre_x_m = 0.0, centre_y_m = 0.0))]
    fn new(width: usize, cell_m: f64, window: usize, height: Option<usize>, centre_x_m: f64, centre_y_m: f64) -> PyResult<Self> {
        let grid = CartesianGrid {
            width,
            height: height.unwrap_or(width),
            cell_m,
            centre_x_m,
            centre_y_m,
            frame: ImageFrame::World,
        };
        Ok(Self {
            inner: SlidingIntegrator::new(grid, window).py()?,
        })
    }

    /// A plan on this integrator's grid: `world_from_radar` float64 (3,) or (azimuths, 3).
    #[pyo3(signature = (range_m, azimuth_rad, world_from_radar, *, gate_min_m = None,
        gate_max_m = None, max_azimuth_gap_rad = None))]
    #[allow(clippy::too_many_arguments)]
    fn plan(
        &self,
        py: Python<'_>,
        range_m: &Bound<'_, PyAny>,
        azimuth_rad: &Bound<'_, PyAny>,
        world_from_radar: &Bound<'_, PyAny>,
        gate_min_m: Option<f64>,
        gate_max_m: Option<f64>,
        max_azimuth_gap_rad: Option<f64>,
    ) -> PyResult<PyCartesianPlan> {
        let inner = build_plan(
            py,
            range_m,
            azimuth_rad,
            *self.inner.grid(),
            Some(world_from_radar),
            gate_min_m,
            gate_max_m,
            max_azimuth_gap_rad,
            f32::NAN,
        )?;
        Ok(PyCartesianPlan { inner })
    }

    /// Adds the newest scan (resampled by `plan`, built on this grid); when the window is
    /// full the oldest leaves. `scale`: "db" (values in dB × `db_per_unit`) or "linear".
    #[pyo3(signature = (plan, power, *, scale = "db", db_per_unit = 1.0))]
    fn push(&mut self, py: Python<'_>, plan: &PyCartesianPlan, power: &Bound<'_, PyAny>, scale: &str, db_per_unit: f64) -> PyResult<()> {
        let p = array_arg::<f32>(power, "power", "float32", 2)?;
        let ps = slice(&p, "power")?;
        let scale = parse_scale(scale, db_per_unit)?;
        let inner = &mut self.inner;
        let plan = &plan.inner;
        py.detach(|| inner.push(plan, ps, scale)).py()
    }

    /// Mean linear power of the window, float32 (height, width); NaN where no scan reached.
    fn mean_linear<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let g = *self.inner.grid();
        let mut out = vec![0.0f32; g.cells()];
        self.inner.mean_linear_into(&mut out).py()?;
        Ok(Array2::from_shape_vec((g.height, g.width), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    /// Mean power of the window in dB, float32 (height, width); NaN where no scan reached.
    fn mean_db<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let g = *self.inner.grid();
        let mut out = vec![0.0f32; g.cells()];
        self.inner.mean_db_into(&mut out).py()?;
        Ok(Array2::from_shape_vec((g.height, g.width), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    /// uint32 (height, width): how many of the window's scans reached each cell.
    fn counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<u32>>> {
        let g = *self.inner.grid();
        Ok(Array2::from_shape_vec((g.height, g.width), self.inner.counts().to_vec())
            .map_err(|e| PyValueError::new_err(e.to_string()))?
            .into_pyarray(py))
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Scans in the window now.
    #[getter]
    fn scans(&self) -> usize {
        self.inner.scans()
    }
    #[getter]
    fn window(&self) -> usize {
        self.inner.window()
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.grid().width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.grid().height
    }
    #[getter]
    fn cell_m(&self) -> f64 {
        self.inner.grid().cell_m
    }
    #[getter]
    fn centre_m(&self) -> (f64, f64) {
        (self.inner.grid().centre_x_m, self.inner.grid().centre_y_m)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCartesianPlan>()?;
    m.add_class::<PyDeadReckoner>()?;
    m.add_class::<PySpatialIntegrator>()?;
    m.add_class::<PySlidingIntegrator>()?;
    m.add_function(wrap_pyfunction!(check_polar_scan, m)?)?;
    let f = wrap_pyfunction!(equivalent_number_of_looks_py, m)?;
    m.add("equivalent_number_of_looks", f)?;
    Ok(())
}
