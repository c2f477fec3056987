//! Bindings of `k2pi_core::image_stage` (the pipeline's scan image and integrated image):
//! argument conversion, GIL release around the core call, error mapping. No algorithm here.

use k2pi_core::Pose2;
use k2pi_core::image_stage::{ImageStage, ImageStageConfig, ScanImage, SlidingScanIntegrator, row_times, warp_rigid};
use numpy::ndarray::{Array1, Array2};
use numpy::{Element, IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::errors::IntoPyResult;

/// A C-contiguous numpy array of exactly dtype `T` and `ndim` dimensions, or a
/// TypeError/ValueError naming the argument.
pub(crate) fn array_arg<'py, T: Element>(obj: &Bound<'py, PyAny>, name: &str, dtype: &str, ndim: usize) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let Ok(arr) = obj.cast::<PyArrayDyn<T>>() else {
        let got = match obj.getattr("dtype") {
            Ok(d) => format!("dtype {}", d.str().map(|s| s.to_string()).unwrap_or_default()),
            Err(_) => obj.get_type().name().map(|s| s.to_string()).unwrap_or_default(),
        };
        return Err(PyTypeError::new_err(format!("{name} must be a numpy array of dtype {dtype}, got {got}")));
    };
    let ro = arr.readonly();
    if ro.ndim() != ndim {
        return Err(PyValueError::new_err(format!("{name} must have {ndim} dimension(s), got shape {:?}", ro.shape())));
    }
    if !ro.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")));
    }
    Ok(ro)
}

pub(crate) fn slice<'a, T: Element>(arr: &'a PyReadonlyArrayDyn<'_, T>, name: &str) -> PyResult<&'a [T]> {
    arr.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be C-contiguous")))
}

/// One pose `(x_m, y_m, yaw_rad)` from any sequence of 3 floats (kept as given; the core
/// checks finiteness).
pub(crate) fn pose_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Pose2> {
    let v: Vec<f64> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a sequence of 3 floats (x_m, y_m, yaw_rad)")))?;
    if v.len() != 3 {
        return Err(PyValueError::new_err(format!("{name} must have 3 values (x_m, y_m, yaw_rad), got {}", v.len())));
    }
    Ok(Pose2 { x_m: v[0], y_m: v[1], yaw_rad: v[2] })
}

/// The pipeline's image stage, planned once (see `docs/pipeline.md`, steps 3–4).
#[pyclass(name = "ImageStage", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyImageStage {
    inner: ImageStage,
}

#[pymethods]
impl PyImageStage {
    #[new]
    #[pyo3(signature = (range_m, azimuths, width, cell_m, *, gate_min_m = 4.0, max_azimuth_gap_rad = 4f64.to_radians(),
        height_difference_m = 0.0, motion_compensation = true, normalise = false, highpass_sigma_m = 0.0, floor_db = 0.0,
        north_up = true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        range_m: &Bound<'_, PyAny>,
        azimuths: usize,
        width: usize,
        cell_m: f64,
        gate_min_m: f64,
        max_azimuth_gap_rad: f64,
        height_difference_m: f64,
        motion_compensation: bool,
        normalise: bool,
        highpass_sigma_m: f64,
        floor_db: f32,
        north_up: bool,
    ) -> PyResult<Self> {
        let r = array_arg::<f64>(range_m, "range_m", "float64", 1)?;
        let rs = slice(&r, "range_m")?;
        let cfg = ImageStageConfig {
            azimuths,
            width,
            cell_m,
            gate_min_m,
            max_azimuth_gap_rad,
            height_difference_m,
            motion_compensation,
            normalise,
            highpass_sigma_m,
            floor_db,
            north_up,
        };
        let inner = py.detach(|| ImageStage::new(rs, cfg)).py()?;
        Ok(Self { inner })
    }

    /// `True` if scan images are drawn north-up at the radar's mid position (else in the
    /// radar frame at mid time).
    #[getter]
    fn north_up(&self) -> bool {
        self.inner.config().north_up
    }

    /// (azimuths per revolution, width) of the plan.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        let c = self.inner.config();
        (c.azimuths, c.width)
    }

    /// `(t_mid_s, t_rows_s)`: the scan's mid time and the time of each row of the polar grid.
    fn row_times<'py>(&self, py: Python<'py>, t_s: &Bound<'py, PyAny>, azimuth_rad: &Bound<'py, PyAny>) -> PyResult<(f64, Bound<'py, PyArray1<f64>>)> {
        let t = array_arg::<f64>(t_s, "t_s", "float64", 1)?;
        let a = array_arg::<f64>(azimuth_rad, "azimuth_rad", "float64", 1)?;
        let mut out = vec![0.0; self.inner.config().azimuths];
        let mid = row_times(slice(&t, "t_s")?, slice(&a, "azimuth_rad")?, &mut out).py()?;
        Ok((mid, Array1::from_vec(out).into_pyarray(py)))
    }

    /// One revolution → a new `ScanImage`. `azimuth_rad` float64 (m,), `power` float32
    /// (m, bins) dB, `world_from_radar_mid` (3,), `world_from_radar_rows` float64 (azimuths, 3).
    fn scan_image(
        &mut self,
        py: Python<'_>,
        azimuth_rad: &Bound<'_, PyAny>,
        power: &Bound<'_, PyAny>,
        world_from_radar_mid: &Bound<'_, PyAny>,
        world_from_radar_rows: &Bound<'_, PyAny>,
    ) -> PyResult<PyScanImage> {
        let a = array_arg::<f64>(azimuth_rad, "azimuth_rad", "float64", 1)?;
        let p = array_arg::<f32>(power, "power", "float32", 2)?;
        let bins = self.inner.range_m().len();
        if p.shape() != [a.len(), bins] {
            return Err(PyValueError::new_err(format!(
                "power must have shape ({}, {bins}) = (len(azimuth_rad), range bins), got {:?}",
                a.len(),
                p.shape()
            )));
        }
        let mid = pose_arg(world_from_radar_mid, "world_from_radar_mid")?;
        let rows_arr = array_arg::<f64>(world_from_radar_rows, "world_from_radar_rows", "float64", 2)?;
        let n = self.inner.config().azimuths;
        if rows_arr.shape() != [n, 3] {
            return Err(PyValueError::new_err(format!("world_from_radar_rows must have shape ({n}, 3), got {:?}", rows_arr.shape())));
        }
        let rows: Vec<Pose2> = slice(&rows_arr, "world_from_radar_rows")?
            .chunks_exact(3)
            .map(|v| Pose2 { x_m: v[0], y_m: v[1], yaw_rad: v[2] })
            .collect();
        let (asl, psl) = (slice(&a, "azimuth_rad")?, slice(&p, "power")?);
        let mut out = ScanImage::new(self.inner.config().width);
        let inner = &mut self.inner;
        py.detach(|| inner.scan_image_into(asl, psl, mid, &rows, &mut out)).py()?;
        Ok(PyScanImage { inner: out })
    }

    /// `(image, valid_fraction)`: the integrated image (float32 (W, W) dB, NaN = empty) of
    /// `scans` (a sequence of `ScanImage`) in the image frame `image_from_world` (3,).
    fn integrate<'py>(&mut self, py: Python<'py>, scans: Vec<Bound<'py, PyScanImage>>, image_from_world: &Bound<'py, PyAny>) -> PyResult<(Bound<'py, PyArray2<f32>>, f64)> {
        let pose = pose_arg(image_from_world, "image_from_world")?;
        let refs: Vec<&ScanImage> = scans.iter().map(|s| &s.get().inner).collect();
        let w = self.inner.config().width;
        let mut out = vec![0.0f32; w * w];
        let inner = &mut self.inner;
        let frac = py.detach(|| inner.integrate_into(&refs, pose, &mut out)).py()?;
        let arr = Array2::from_shape_vec((w, w), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok((arr.into_pyarray(py), frac))
    }
}

/// One scan image: linear power (0 = empty) drawn north-up at the radar's mid position, the
/// radar's pose at mid time (`world_from_radar`) and the image grid's (`world_from_image`).
#[pyclass(name = "ScanImage", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyScanImage {
    inner: ScanImage,
}

#[pymethods]
impl PyScanImage {
    /// Width = height in cells.
    #[getter]
    fn width(&self) -> usize {
        self.inner.width()
    }
    /// `world_from_radar` at the scan's mid time, (x_m, y_m, yaw_rad).
    #[getter]
    fn world_from_radar(&self) -> (f64, f64, f64) {
        let p = self.inner.world_from_radar();
        (p.x_m, p.y_m, p.yaw_rad)
    }
    /// The pose of the image's own grid (x right, y up, origin at the centre) in the world,
    /// (x_m, y_m, yaw_rad): north-up at the radar's mid position when it was made
    /// (`world_from_radar ∘ radar_from_image`; a `moved` image turns with its radar).
    #[getter]
    fn world_from_image(&self) -> (f64, f64, f64) {
        let p = self.inner.world_from_image();
        (p.x_m, p.y_m, p.yaw_rad)
    }
    /// A copy of this scan with its frame at `world_from_radar` (x_m, y_m, yaw_rad).
    fn moved(&self, world_from_radar: &Bound<'_, PyAny>) -> PyResult<PyScanImage> {
        let p = pose_arg(world_from_radar, "world_from_radar")?;
        Ok(PyScanImage { inner: self.inner.moved(p) })
    }
    /// Number of cells holding data.
    #[getter]
    fn valid_cells(&self) -> usize {
        self.inner.valid_cells()
    }
    /// A copy of the linear power, float32 (W, W), 0 where empty.
    fn linear_power<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let w = self.inner.width();
        let arr = Array2::from_shape_vec((w, w), self.inner.linear_power().to_vec()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }
    fn __repr__(&self) -> String {
        let p = self.inner.world_from_radar();
        format!("ScanImage(width={}, valid_cells={}, world_from_radar=({:.3}, {:.3}, {:.4}))", self.inner.width(), self.inner.valid_cells(), p.x_m, p.y_m, p.yaw_rad)
    }
}

/// The onboard integrator of scan images: per revolution one `ScanImage` enters the window
/// of the last `window` scans (warped once into a fixed north-up grid centred at `centre`)
/// and the oldest leaves; exact window sums (no subtraction), the mean in dB. See
/// `docs/imaging.md` ("Onboard sliding window of scan images").
#[pyclass(name = "SlidingScanIntegrator", module = "k2pi._core")]
#[derive(Debug)]
pub struct PySlidingScanIntegrator {
    inner: SlidingScanIntegrator,
}

impl PySlidingScanIntegrator {
    fn image(&self, py: Python<'_>, v: Vec<f32>) -> PyResult<Py<PyArray2<f32>>> {
        let w = self.inner.width();
        let arr = Array2::from_shape_vec((w, w), v).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py).unbind())
    }
}

#[pymethods]
impl PySlidingScanIntegrator {
    #[new]
    #[pyo3(signature = (width, cell_m, window = 10, centre = (0.0, 0.0)))]
    fn new(width: usize, cell_m: f64, window: usize, centre: (f64, f64)) -> PyResult<Self> {
        Ok(Self { inner: SlidingScanIntegrator::new(width, cell_m, window, centre.0, centre.1).py()? })
    }
    /// Adds the newest scan image (same width); when the window is full the oldest leaves.
    fn push(&mut self, py: Python<'_>, scan: &Bound<'_, PyScanImage>) -> PyResult<()> {
        let s = &scan.get().inner;
        let inner = &mut self.inner;
        py.detach(|| inner.push(s)).py()
    }
    /// Re-centres the grid on (x_m, y_m) (nearest whole cell) and pushes the scan, in one
    /// pass: the grid follows the vehicle at every revolution. Returns the shift (east,
    /// north) in cells; cells entering the grid start empty. On an error nothing changes.
    fn push_at(&mut self, py: Python<'_>, scan: &Bound<'_, PyScanImage>, x_m: f64, y_m: f64) -> PyResult<(i64, i64)> {
        let s = &scan.get().inner;
        let inner = &mut self.inner;
        py.detach(|| inner.push_at(s, x_m, y_m)).py()
    }
    /// The window's mean in dB, float32 (W, W), NaN where empty (a copy).
    fn mean_db(&self, py: Python<'_>) -> PyResult<Py<PyArray2<f32>>> {
        self.image(py, self.inner.mean_db().to_vec())
    }
    /// The window's mask sums (Σ of the warped valid masks; data where > 0.5), float32 (W, W).
    fn mask_sums(&mut self, py: Python<'_>) -> PyResult<Py<PyArray2<f32>>> {
        let mut out = vec![0.0f32; self.inner.width() * self.inner.width()];
        self.inner.mask_sums_into(&mut out).py()?;
        self.image(py, out)
    }
    /// The window's linear power sums, float32 (W, W).
    fn power_sums(&self, py: Python<'_>) -> PyResult<Py<PyArray2<f32>>> {
        let mut out = vec![0.0f32; self.inner.width() * self.inner.width()];
        self.inner.power_sums_into(&mut out).py()?;
        self.image(py, out)
    }
    /// Moves the grid by whole cells so that its centre is nearest to (x_m, y_m); returns the
    /// shift (east, north) in cells. Cells entering the grid start empty.
    fn recentre(&mut self, x_m: f64, y_m: f64) -> PyResult<(i64, i64)> {
        self.inner.recentre(x_m, y_m).py()
    }
    /// Forgets every scan (keeps the centre).
    fn reset(&mut self) {
        self.inner.reset();
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.width()
    }
    #[getter]
    fn cell_m(&self) -> f64 {
        self.inner.cell_m()
    }
    #[getter]
    fn window(&self) -> usize {
        self.inner.window()
    }
    /// Scans in the window now.
    #[getter]
    fn scans(&self) -> usize {
        self.inner.scans()
    }
    /// Scans pushed since the last reset.
    #[getter]
    fn pushed(&self) -> usize {
        self.inner.pushed()
    }
    /// The grid centre in the world, (x_m, y_m).
    #[getter]
    fn centre(&self) -> (f64, f64) {
        self.inner.centre_m()
    }
    /// The grid's frame (−centre_x, −centre_y, 0), as `ImageStage.integrate` takes it.
    #[getter]
    fn image_from_world(&self) -> (f64, f64, f64) {
        let p = self.inner.image_from_world();
        (p.x_m, p.y_m, p.yaw_rad)
    }
    /// Fraction of the grid's cells holding data.
    #[getter]
    fn valid_fraction(&self) -> f64 {
        self.inner.valid_fraction()
    }
    fn __repr__(&self) -> String {
        let (x, y) = self.inner.centre_m();
        format!("SlidingScanIntegrator(width={}, cell_m={}, window={}, scans={}, centre=({x:.2}, {y:.2}))", self.inner.width(), self.inner.cell_m(), self.inner.window(), self.inner.scans())
    }
}

/// `src` float32 (W, W) drawn in frame A (map layout, origin at the centre, cells of
/// `cell_m`) resampled into frame B (`b_from_a`), bilinear, 0 outside.
#[pyfunction]
#[pyo3(name = "warp_rigid")]
fn warp_rigid_py<'py>(py: Python<'py>, src: &Bound<'py, PyAny>, cell_m: f64, b_from_a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let a = array_arg::<f32>(src, "src", "float32", 2)?;
    let (h, w) = (a.shape()[0], a.shape()[1]);
    if h != w {
        return Err(PyValueError::new_err(format!("src must be square, got shape ({h}, {w})")));
    }
    let pose = pose_arg(b_from_a, "b_from_a")?;
    let s = slice(&a, "src")?;
    let mut out = vec![0.0f32; w * w];
    py.detach(|| warp_rigid(s, w, cell_m, pose, &mut out)).py()?;
    let arr = Array2::from_shape_vec((w, w), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyImageStage>()?;
    m.add_class::<PyScanImage>()?;
    m.add_class::<PySlidingScanIntegrator>()?;
    m.add_function(wrap_pyfunction!(warp_rigid_py, m)?)?;
    Ok(())
}
