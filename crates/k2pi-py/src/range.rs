//! Bindings of `k2pi_core::{window, range, detect}`: `Window`, `window_info`,
//! `RangeProcessor` (with `.detect`). Arrays are taken as zero-copy read-only views and
//! checked (dtype, shape, contiguity) with errors naming the argument; the core call runs
//! with the interpreter released.

use std::sync::Mutex;

use k2pi_core::detect::{CfarConfig, CfarMethod, DetectScratch, Detector, PairingConfig, Target, Threshold};
use k2pi_core::range::{Beats, DcRemoval, RangeOptions, RangeProcessor, RangeScratch};
use k2pi_core::window::Window;
use numpy::{
    Complex32, IntoPyArray, PyArray1, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyReadwriteArrayDyn, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::config::PyRadarConfig;
use crate::errors::{InvalidInputError, IntoPyResult};

/// A spectral window: `Window("hann")`, `Window("kaiser:8.6")`; periodic coefficients.
#[pyclass(name = "Window", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyWindow {
    inner: Window,
}

#[pymethods]
impl PyWindow {
    #[new]
    fn new(name: &str) -> PyResult<Self> {
        Ok(Self {
            inner: Window::parse(name).py()?,
        })
    }
    /// Canonical name.
    #[getter]
    fn name(&self) -> String {
        self.inner.name()
    }
    /// Periodic coefficients of length n (float64).
    fn coefficients<'py>(&self, py: Python<'py>, n: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        check_n(n)?;
        Ok(self.inner.coefficients(n).into_pyarray(py))
    }
    /// Symmetric coefficients of length n (float64).
    fn symmetric<'py>(&self, py: Python<'py>, n: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        check_n(n)?;
        Ok(self.inner.symmetric(n).into_pyarray(py))
    }
    /// Σw/N.
    fn coherent_gain(&self, n: usize) -> PyResult<f64> {
        check_n(n)?;
        Ok(self.inner.coherent_gain(n))
    }
    /// N·Σw²/(Σw)², in bins.
    fn enbw_bins(&self, n: usize) -> PyResult<f64> {
        check_n(n)?;
        Ok(self.inner.enbw_bins(n))
    }
    /// Measured peak side-lobe level (dB, negative).
    fn peak_sidelobe_db(&self, n: usize) -> PyResult<f64> {
        check_n(n)?;
        Ok(self.inner.peak_sidelobe_db(n))
    }
    fn __repr__(&self) -> String {
        format!("Window('{}')", self.inner.name())
    }
}

fn check_n(n: usize) -> PyResult<()> {
    if !(4..=1 << 20).contains(&n) {
        return Err(InvalidInputError::new_err(format!("n = {n} is out of range: must be in [4, 1048576]")));
    }
    Ok(())
}

/// `window_info(name, n)` → dict with name, coherent_gain, enbw_bins, peak_sidelobe_db.
#[pyfunction]
fn window_info<'py>(py: Python<'py>, name: &str, n: usize) -> PyResult<Bound<'py, PyDict>> {
    let w = PyWindow::new(name)?;
    let d = PyDict::new(py);
    d.set_item("name", w.name())?;
    d.set_item("coherent_gain", w.coherent_gain(n)?)?;
    d.set_item("enbw_bins", w.enbw_bins(n)?)?;
    d.set_item("peak_sidelobe_db", w.peak_sidelobe_db(n)?)?;
    Ok(d)
}

/// Range processing planned once (see `docs/signal-processing.md`).
#[pyclass(name = "RangeProcessor", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyRangeProcessor {
    inner: RangeProcessor,
    scratch: Mutex<RangeScratch>,
    detect_scratch: Mutex<DetectScratch>,
}

/// A typed, contiguous view of `beats` and its shape.
enum View<'py> {
    I16(PyReadonlyArrayDyn<'py, i16>),
    F32(PyReadonlyArrayDyn<'py, f32>),
    C32(PyReadonlyArrayDyn<'py, Complex32>),
}

impl View<'_> {
    fn beats(&self) -> PyResult<Beats<'_>> {
        let err = |_| PyValueError::new_err("beats must be C-contiguous (use numpy.ascontiguousarray)");
        Ok(match self {
            View::I16(a) => Beats::I16(a.as_slice().map_err(err)?),
            View::F32(a) => Beats::F32(a.as_slice().map_err(err)?),
            View::C32(a) => Beats::C32(a.as_slice().map_err(err)?),
        })
    }
}

fn view<'py>(obj: &Bound<'py, PyAny>, what: &str, expected_shape: &str, ndim: usize) -> PyResult<(View<'py>, Vec<usize>)> {
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{what} must be a numpy array of int16, float32 or complex64 with shape {expected_shape}, got {}",
            obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into())
        ))
    })?;
    let shape = arr.shape().to_vec();
    let dtype = arr.dtype();
    let py = obj.py();
    let v = if dtype.is_equiv_to(&numpy::dtype::<i16>(py)) {
        View::I16(obj.extract()?)
    } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        View::F32(obj.extract()?)
    } else if dtype.is_equiv_to(&numpy::dtype::<Complex32>(py)) {
        View::C32(obj.extract()?)
    } else {
        return Err(PyTypeError::new_err(format!(
            "{what} must have dtype int16, float32 or complex64, got {} (convert explicitly)",
            dtype.str().map(|s| s.to_string()).unwrap_or_else(|_| "?".into())
        )));
    };
    if shape.len() != ndim {
        return Err(InvalidInputError::new_err(format!(
            "{what}: expected shape {expected_shape}, got {shape:?}"
        )));
    }
    if shape.contains(&0) {
        return Err(InvalidInputError::new_err(format!("{what} is empty (shape {shape:?})")));
    }
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{what} must be C-contiguous (use numpy.ascontiguousarray)"
        )));
    }
    Ok((v, shape))
}

fn velocities(obj: Option<&Bound<'_, PyAny>>, azimuths: usize) -> PyResult<Option<Vec<f64>>> {
    let Some(o) = obj else { return Ok(None) };
    if o.is_none() {
        return Ok(None);
    }
    let arr = o.cast::<PyArray1<f64>>().map_err(|_| {
        PyTypeError::new_err(format!(
            "stationary_radial_velocity_mps must be a float64 numpy array of shape ({azimuths},) or None"
        ))
    })?;
    let ro = arr.readonly();
    let v = ro.as_slice().map_err(|_| PyValueError::new_err("stationary_radial_velocity_mps must be contiguous"))?;
    if v.len() != azimuths {
        return Err(InvalidInputError::new_err(format!(
            "stationary_radial_velocity_mps: expected shape ({azimuths},), got ({},)",
            v.len()
        )));
    }
    Ok(Some(v.to_vec()))
}

#[pymethods]
impl PyRangeProcessor {
    #[new]
    #[pyo3(signature = (config, window = "hann", zero_pad_factor = 1, dc_removal = "mean"))]
    fn new(config: &Bound<'_, PyAny>, window: &str, zero_pad_factor: i64, dc_removal: &str) -> PyResult<Self> {
        let cfg = config.cast::<PyRadarConfig>().map_err(|_| {
            PyTypeError::new_err("config must be a k2pi.RadarConfig")
        })?;
        if !(1..=64).contains(&zero_pad_factor) {
            return Err(InvalidInputError::new_err(format!(
                "zero_pad_factor = {zero_pad_factor} is out of range: must be an integer in [1, 64]"
            )));
        }
        let options = RangeOptions {
            window: Window::parse(window).py()?,
            zero_pad_factor: zero_pad_factor as usize,
            dc_removal: DcRemoval::parse(dc_removal).py()?,
        };
        let inner = RangeProcessor::new(&cfg.get().inner, options).py()?;
        let scratch = Mutex::new(inner.make_scratch());
        Ok(Self {
            inner,
            scratch,
            detect_scratch: Mutex::new(DetectScratch::default()),
        })
    }

    /// Range of each gated bin (m), float64 (bins,).
    #[getter]
    fn range_axis_m<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.range_axis_m().into_pyarray(py)
    }
    /// Number of gated bins.
    #[getter]
    fn bins(&self) -> usize {
        self.inner.bins()
    }
    /// FFT length (samples · zero_pad_factor).
    #[getter]
    fn fft_len(&self) -> usize {
        self.inner.fft_len()
    }
    /// Samples per ramp.
    #[getter]
    fn samples(&self) -> usize {
        self.inner.samples()
    }
    /// Range spacing of the FFT grid (m).
    #[getter]
    fn bin_m(&self) -> f64 {
        self.inner.bin_m()
    }
    /// First gated FFT bin.
    #[getter]
    fn gate_lo(&self) -> usize {
        self.inner.gate_lo()
    }
    /// Window name.
    #[getter]
    fn window(&self) -> String {
        self.inner.options().window.name()
    }
    /// Zero padding factor.
    #[getter]
    fn zero_pad_factor(&self) -> usize {
        self.inner.options().zero_pad_factor
    }
    /// What the calibration adds to 10·log10|X|² (dB), for real or complex input.
    #[pyo3(signature = (complex = false))]
    fn calibration_db(&self, complex: bool) -> f64 {
        self.inner.calibration_db(complex)
    }

    /// Power spectra (dB) of a revolution: beats (azimuths, 2, samples) int16/float32/complex64
    /// → float32 (azimuths, bins); ramp 0 = up, 1 = down.
    #[pyo3(signature = (beats, stationary_radial_velocity_mps = None))]
    fn process<'py>(
        &self,
        py: Python<'py>,
        beats: &Bound<'py, PyAny>,
        stationary_radial_velocity_mps: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.inner.samples();
        let shape_txt = format!("(azimuths, 2, {n})");
        let (v, shape) = view(beats, "beats", &shape_txt, 3)?;
        if shape[1] != 2 || shape[2] != n {
            return Err(InvalidInputError::new_err(format!("beats: expected shape {shape_txt}, got {shape:?}")));
        }
        let az = shape[0];
        let vel = velocities(stationary_radial_velocity_mps, az)?;
        let b = v.beats()?;
        let mut out = vec![0f32; az * self.inner.bins()];
        py.detach(|| {
            let mut s = self.scratch.lock().map_err(|_| k2pi_core::K2piError::invalid("RangeProcessor", "scratch poisoned"))?;
            self.inner.process(b, az, vel.as_deref(), &mut out, &mut s)
        })
        .py()?;
        let arr = out.into_pyarray(py);
        arr.reshape([az, self.inner.bins()])
    }

    /// Per-ramp spectra (dB): beats (ramps, samples) → float32 (ramps, bins); no Doppler handling.
    fn process_ramps<'py>(&self, py: Python<'py>, beats: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.inner.samples();
        let shape_txt = format!("(ramps, {n})");
        let (v, shape) = view(beats, "beats", &shape_txt, 2)?;
        if shape[1] != n {
            return Err(InvalidInputError::new_err(format!("beats: expected shape {shape_txt}, got {shape:?}")));
        }
        let rows = shape[0];
        let b = v.beats()?;
        let mut out = vec![0f32; rows * self.inner.bins()];
        py.detach(|| {
            let mut s = self.scratch.lock().map_err(|_| k2pi_core::K2piError::invalid("RangeProcessor", "scratch poisoned"))?;
            self.inner.process_ramps(b, rows, &mut out, &mut s)
        })
        .py()?;
        out.into_pyarray(py).reshape([rows, self.inner.bins()])
    }

    /// As `process_ramps`, writing into `out` (float32 (ramps, bins), C-contiguous): no allocation.
    fn process_ramps_into<'py>(&self, py: Python<'py>, beats: &Bound<'py, PyAny>, out: &Bound<'py, PyAny>) -> PyResult<()> {
        let n = self.inner.samples();
        let shape_txt = format!("(ramps, {n})");
        let (v, shape) = view(beats, "beats", &shape_txt, 2)?;
        if shape[1] != n {
            return Err(InvalidInputError::new_err(format!("beats: expected shape {shape_txt}, got {shape:?}")));
        }
        let rows = shape[0];
        let out_arr = out
            .cast::<PyArrayDyn<f32>>()
            .map_err(|_| PyTypeError::new_err("out must be a float32 numpy array of shape (ramps, bins)"))?;
        let want = [rows, self.inner.bins()];
        if out_arr.shape() != want {
            return Err(InvalidInputError::new_err(format!(
                "out: expected shape {want:?}, got {:?}",
                out_arr.shape()
            )));
        }
        let mut rw: PyReadwriteArrayDyn<'py, f32> = out_arr
            .try_readwrite()
            .map_err(|_| PyValueError::new_err("out must be writeable and not aliased"))?;
        let o = rw.as_slice_mut().map_err(|_| PyValueError::new_err("out must be C-contiguous"))?;
        let b = v.beats()?;
        py.detach(|| {
            let mut s = self.scratch.lock().map_err(|_| k2pi_core::K2piError::invalid("RangeProcessor", "scratch poisoned"))?;
            self.inner.process_ramps(b, rows, o, &mut s)
        })
        .py()
    }

    /// Targets of a revolution as a structured array (azimuth, range_m, radial_velocity_mps,
    /// power_db). CFAR per ramp (method "ca" or "os"), threshold from `pfa` or `threshold_db`.
    #[pyo3(signature = (beats, stationary_radial_velocity_mps = None, method = "ca", pfa = 1e-6,
        threshold_db = None, guard_cells = None, training_cells = None, os_rank = 0.75,
        max_radial_velocity_mps = 20.0))]
    #[allow(clippy::too_many_arguments)]
    fn detect<'py>(
        &self,
        py: Python<'py>,
        beats: &Bound<'py, PyAny>,
        stationary_radial_velocity_mps: Option<&Bound<'py, PyAny>>,
        method: &str,
        pfa: f64,
        threshold_db: Option<f64>,
        guard_cells: Option<i64>,
        training_cells: Option<i64>,
        os_rank: f64,
        max_radial_velocity_mps: f64,
    ) -> PyResult<Bound<'py, PyAny>> {
        let zpf = self.inner.options().zero_pad_factor as i64;
        let method = match method {
            "ca" => CfarMethod::CellAveraging,
            "os" => CfarMethod::OrderedStatistic { rank: os_rank },
            other => {
                return Err(InvalidInputError::new_err(format!("method must be 'ca' or 'os', got '{other}'")));
            }
        };
        let cells = |v: Option<i64>, default: i64, name: &str| -> PyResult<usize> {
            let v = v.unwrap_or(default);
            if !(0..=1000).contains(&v) {
                return Err(InvalidInputError::new_err(format!("{name} = {v} is out of range: must be in [0, 1000]")));
            }
            Ok(v as usize)
        };
        let cfar = CfarConfig {
            method,
            guard_cells: cells(guard_cells, 2 * zpf, "guard_cells")?,
            training_cells: cells(training_cells, 8 * zpf, "training_cells")?,
            threshold: match threshold_db {
                Some(d) => Threshold::OffsetDb(d),
                None => Threshold::FalseAlarm(pfa),
            },
        };
        let det = Detector::new(cfar, PairingConfig { max_radial_velocity_mps }).py()?;
        let n = self.inner.samples();
        let shape_txt = format!("(azimuths, 2, {n})");
        let (v, shape) = view(beats, "beats", &shape_txt, 3)?;
        if shape[1] != 2 || shape[2] != n {
            return Err(InvalidInputError::new_err(format!("beats: expected shape {shape_txt}, got {shape:?}")));
        }
        let az = shape[0];
        let vel = velocities(stationary_radial_velocity_mps, az)?;
        let b = v.beats()?;
        let mut targets: Vec<Target> = Vec::new();
        py.detach(|| {
            let mut s = self.scratch.lock().map_err(|_| k2pi_core::K2piError::invalid("RangeProcessor", "scratch poisoned"))?;
            let mut d = self
                .detect_scratch
                .lock()
                .map_err(|_| k2pi_core::K2piError::invalid("RangeProcessor", "scratch poisoned"))?;
            det.detect(&self.inner, b, az, vel.as_deref(), &mut targets, &mut s, &mut d)
        })
        .py()?;
        let np = py.import("numpy")?;
        let fields = PyList::new(
            py,
            [("azimuth", "<i8"), ("range_m", "<f8"), ("radial_velocity_mps", "<f8"), ("power_db", "<f8")],
        )?;
        let arr = np.call_method1("empty", (targets.len(), fields))?;
        let az_v: Vec<i64> = targets.iter().map(|t| t.azimuth as i64).collect();
        arr.set_item("azimuth", az_v.into_pyarray(py))?;
        let col = |f: fn(&Target) -> f64| targets.iter().map(f).collect::<Vec<f64>>();
        arr.set_item("range_m", col(|t| t.range_m).into_pyarray(py))?;
        arr.set_item("radial_velocity_mps", col(|t| t.radial_velocity_mps).into_pyarray(py))?;
        arr.set_item("power_db", col(|t| t.power_db).into_pyarray(py))?;
        Ok(arr)
    }

    fn __repr__(&self) -> String {
        format!(
            "RangeProcessor(window='{}', zero_pad_factor={}, bins={}, bin_m={:.4})",
            self.inner.options().window.name(),
            self.inner.options().zero_pad_factor,
            self.inner.bins(),
            self.inner.bin_m()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyWindow>()?;
    m.add_class::<PyRangeProcessor>()?;
    m.add_function(pyo3::wrap_pyfunction!(window_info, m)?)?;
    Ok(())
}
