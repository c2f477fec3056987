//! Binding of `k2pi_core::sim::Simulator`: a run streamed revolution by revolution.
//! The synthesis of a revolution runs with the interpreter released.

use k2pi_core::config::RadarConfig;
use k2pi_core::sim::scenario::{Scenario, builtin_names};
use k2pi_core::sim::{Revolution, Simulator};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::{PyStopIteration, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyInt, PyString};

use crate::config::PyRadarConfig;
use crate::errors::{IntoPyResult, InvalidInputError};

/// A structured numpy array with float64 `fields`, from row-major `data` (n × fields).
fn structured<'py>(py: Python<'py>, fields: &[&str], data: Vec<f64>) -> PyResult<Bound<'py, PyAny>> {
    let k = fields.len();
    let n = data.len() / k;
    let np = py.import("numpy")?;
    let spec: Vec<(&str, &str)> = fields.iter().map(|f| (*f, "<f8")).collect();
    let dtype = np.call_method1("dtype", (spec,))?;
    let arr = data.into_pyarray(py).reshape([n, k])?;
    let view = arr.call_method1("view", (dtype,))?;
    view.call_method1("reshape", (n,))
}

/// One antenna revolution of simulated data (see `k2pi.Simulator`).
#[pyclass(name = "Revolution", module = "k2pi._core", frozen)]
#[derive(Debug)]
pub struct PyRevolution {
    /// Revolution number, from 0.
    #[pyo3(get)]
    index: usize,
    /// float64 (az,): time of each azimuth's up-ramp start (s).
    #[pyo3(get)]
    t_s: Py<PyAny>,
    /// float64 (az,): encoder angle, CCW from the vehicle x axis (rad).
    #[pyo3(get)]
    encoder_angle_rad: Py<PyAny>,
    /// int16 (az, 2, samples): ramp 0 = up, 1 = down.
    #[pyo3(get)]
    beats: Py<PyAny>,
    /// float64 (az, 3): true world_from_vehicle (x_m, y_m, yaw_rad) at each azimuth time.
    #[pyo3(get)]
    true_pose: Py<PyAny>,
    /// structured (t_s, distance_m): distance increments since the previous message.
    #[pyo3(get)]
    odometer: Py<PyAny>,
    /// structured (t_s, heading_rad): clockwise from north, in [0, 2π).
    #[pyo3(get)]
    compass: Py<PyAny>,
    /// structured (t_s, x_m, y_m): noisy position fixes.
    #[pyo3(get)]
    gps: Py<PyAny>,
    /// structured (t_s, x_m, y_m, yaw_rad): true pose at the odometer instants.
    #[pyo3(get)]
    truth: Py<PyAny>,
    /// ADC samples clipped in this revolution.
    #[pyo3(get)]
    clipped_samples: usize,
    /// Scatterer × azimuth echoes synthesised.
    #[pyo3(get)]
    echoes: usize,
}

impl PyRevolution {
    fn from_core(py: Python<'_>, rev: Revolution) -> PyResult<Self> {
        let a = rev.azimuths();
        let n = rev.samples_per_ramp;
        let beats = rev.beats.into_pyarray(py).reshape([a, 2, n])?;
        let pose: Vec<f64> = rev.true_pose.iter().flat_map(|p| p.to_array()).collect();
        let true_pose = pose.into_pyarray(py).reshape([a, 3])?;
        let odo: Vec<f64> = rev.odometer.iter().flat_map(|m| [m.t_s, m.distance_m]).collect();
        let comp: Vec<f64> = rev.compass.iter().flat_map(|m| [m.t_s, m.heading_rad]).collect();
        let gps: Vec<f64> = rev.gps.iter().flat_map(|m| [m.t_s, m.x_m, m.y_m]).collect();
        let truth: Vec<f64> = rev.truth.iter().flat_map(|m| [m.t_s, m.x_m, m.y_m, m.yaw_rad]).collect();
        Ok(Self {
            index: rev.index,
            t_s: rev.t_s.into_pyarray(py).into_any().unbind(),
            encoder_angle_rad: rev.encoder_angle_rad.into_pyarray(py).into_any().unbind(),
            beats: beats.into_any().unbind(),
            true_pose: true_pose.into_any().unbind(),
            odometer: structured(py, &["t_s", "distance_m"], odo)?.unbind(),
            compass: structured(py, &["t_s", "heading_rad"], comp)?.unbind(),
            gps: structured(py, &["t_s", "x_m", "y_m"], gps)?.unbind(),
            truth: structured(py, &["t_s", "x_m", "y_m", "yaw_rad"], truth)?.unbind(),
            clipped_samples: rev.clipped_samples,
            echoes: rev.echoes,
        })
    }
}

#[pymethods]
impl PyRevolution {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.beats.bind(py).getattr("shape")?.repr()?.to_string();
        Ok(format!(
            "Revolution(index={}, beats{}, clipped_samples={})",
            self.index, shape, self.clipped_samples
        ))
    }
}

/// The K2Pi sensor simulator: `Simulator(scenario="park", seed=0, config=None)`.
///
/// `scenario` is a built-in name (park, street, field) or a path to a scenario TOML
/// file; `seed` a non-negative integer; `config` a `RadarConfig` (default: k2pi).
/// `next_revolution()` returns the next `Revolution`, or None when the drive is over;
/// iterating over the simulator yields the revolutions.
#[pyclass(name = "Simulator", module = "k2pi._core")]
#[derive(Debug)]
pub struct PySimulator {
    inner: Simulator,
}

fn load_scenario(obj: &Bound<'_, PyAny>) -> PyResult<Scenario> {
    let py = obj.py();
    let text: String = if obj.is_instance_of::<PyString>() {
        obj.extract()?
    } else {
        let os = py.import("os")?;
        let pathlike = os.getattr("PathLike")?;
        if !obj.is_instance(&pathlike)? {
            return Err(PyTypeError::new_err(format!(
                "scenario must be a built-in scenario name or a path (str or os.PathLike), got {}",
                obj.get_type().name()?
            )));
        }
        os.call_method1("fspath", (obj,))?.str()?.to_string()
    };
    if builtin_names().contains(&text.as_str()) {
        return Scenario::builtin(&text).py();
    }
    let path = std::path::Path::new(&text);
    if !path.is_file() {
        return Err(InvalidInputError::new_err(format!(
            "scenario: unknown scenario '{text}': not a built-in scenario ({}) and no such file",
            builtin_names().join(", ")
        )));
    }
    let body = std::fs::read_to_string(path)
        .map_err(|e| InvalidInputError::new_err(format!("scenario: cannot read {text}: {e}")))?;
    Scenario::from_toml_str(&body).map_err(|e| InvalidInputError::new_err(format!("{text}: {e}")))
}

fn extract_seed(obj: &Bound<'_, PyAny>) -> PyResult<u64> {
    if obj.is_instance_of::<PyBool>() || !obj.is_instance_of::<PyInt>() {
        return Err(PyTypeError::new_err(format!(
            "seed must be an int, got {}",
            obj.get_type().name()?
        )));
    }
    obj.extract::<u64>()
        .map_err(|_| InvalidInputError::new_err(format!("seed must be an integer in [0, 2**64), got {obj}")))
}

#[pymethods]
impl PySimulator {
    #[new]
    #[pyo3(signature = (scenario = None, seed = None, config = None))]
    fn new(
        py: Python<'_>,
        scenario: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        config: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let scen = match scenario {
            None => Scenario::builtin("park").py()?,
            Some(obj) => load_scenario(obj)?,
        };
        let seed = match seed {
            None => 0,
            Some(obj) => extract_seed(obj)?,
        };
        let cfg: RadarConfig = match config {
            None => RadarConfig::k2pi(),
            Some(obj) if obj.is_none() => RadarConfig::k2pi(),
            Some(obj) => match obj.cast::<PyRadarConfig>() {
                Ok(c) => c.get().inner.clone(),
                Err(_) => {
                    return Err(PyTypeError::new_err(format!(
                        "config must be a k2pi.RadarConfig or None, got {}",
                        obj.get_type().name()?
                    )));
                }
            },
        };
        let inner = py.detach(move || Simulator::new(scen, seed, cfg)).py()?;
        Ok(Self { inner })
    }

    /// The next revolution, or None when the drive is over (the GIL is released
    /// while its beats are synthesised).
    fn next_revolution(&mut self, py: Python<'_>) -> PyResult<Option<PyRevolution>> {
        let inner = &mut self.inner;
        match py.detach(move || inner.next_revolution()) {
            None => Ok(None),
            Some(rev) => Ok(Some(PyRevolution::from_core(py, rev)?)),
        }
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__(&mut self, py: Python<'_>) -> PyResult<PyRevolution> {
        match self.next_revolution(py)? {
            Some(r) => Ok(r),
            None => Err(PyStopIteration::new_err(())),
        }
    }

    /// Duration of the run (s); whole revolutions only are produced.
    #[getter]
    fn duration_s(&self) -> f64 {
        self.inner.duration_s()
    }

    /// Number of revolutions in the run.
    #[getter]
    fn revolutions(&self) -> usize {
        self.inner.revolutions()
    }

    /// The radar configuration.
    #[getter]
    fn config(&self) -> PyRadarConfig {
        PyRadarConfig {
            inner: self.inner.config().clone(),
        }
    }

    /// The scenario's name (`[scenario] name`).
    #[getter]
    fn scenario_name(&self) -> String {
        self.inner.scenario().name.clone()
    }

    /// The scenario's description.
    #[getter]
    fn scenario_description(&self) -> String {
        self.inner.scenario().description.clone()
    }

    /// Every static scatterer, structured (x_m, y_m, rcs_m2), for plotting.
    fn scene_points<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let data: Vec<f64> = self.inner.scene_points().into_iter().flatten().collect();
        structured(py, &["x_m", "y_m", "rcs_m2"], data)
    }

    /// The occluding wall segments, float64 (walls, 4): x0_m, y0_m, x1_m, y1_m.
    fn walls<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let w = &self.inner.scene().walls;
        let data: Vec<f64> = w.iter().flatten().copied().collect();
        Ok(data.into_pyarray(py).reshape([w.len(), 4])?.into_any())
    }

    /// Front-end filter gain |H(f)| (linear, 1 in the pass band) at beat frequency `beat_hz`.
    fn frontend_gain(&self, beat_hz: f64) -> f64 {
        self.inner.synth().frontend_gain(beat_hz).0
    }

    /// Beat amplitude (LSB) of a point target of RCS `rcs_m2` at slant range `range_m`
    /// on the beam axis, before the front-end filter (the radar equation and the gain staging).
    fn point_amplitude_lsb(&self, rcs_m2: f64, range_m: f64) -> f64 {
        self.inner.beam().amplitude_lsb(rcs_m2, range_m)
    }

    fn __repr__(&self) -> String {
        format!(
            "Simulator(scenario='{}', revolutions={}, duration_s={:.1})",
            self.inner.scenario().name,
            self.inner.revolutions(),
            self.inner.duration_s()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySimulator>()?;
    m.add_class::<PyRevolution>()?;
    Ok(())
}
