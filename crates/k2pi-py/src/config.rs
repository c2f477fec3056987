//! Binding of `k2pi_core::config::RadarConfig`.

use k2pi_core::config::{RadarConfig, Receiver};
use pyo3::exceptions::PyAttributeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::errors::IntoPyResult;

/// Sensor description with units in the names; `RadarConfig()` is the "k2pi" profile.
/// `RadarConfig(profile="k2pi", **overrides)`; every key is validated.
#[pyclass(name = "RadarConfig", module = "k2pi._core", frozen, from_py_object)]
#[derive(Clone, Debug)]
pub struct PyRadarConfig {
    pub inner: RadarConfig,
}

impl PyRadarConfig {
    fn apply(cfg: &mut RadarConfig, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
        if let Some(kw) = overrides {
            for (k, v) in kw.iter() {
                let name: String = k.extract()?;
                if name == "receiver" {
                    let s: String = v.extract().map_err(|_| {
                        pyo3::exceptions::PyTypeError::new_err("receiver must be the string 'real' or 'iq'")
                    })?;
                    cfg.receiver = match s.as_str() {
                        "real" => Receiver::Real,
                        "iq" => Receiver::Iq,
                        _ => {
                            return Err(crate::errors::InvalidInputError::new_err(format!(
                                "radar.receiver must be 'real' or 'iq', got '{s}'"
                            )));
                        }
                    };
                    continue;
                }
                if v.is_instance_of::<pyo3::types::PyBool>() || v.is_instance_of::<PyString>() {
                    return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                        "radar.{name} must be a number"
                    )));
                }
                let x: f64 = v.extract().map_err(|_| {
                    pyo3::exceptions::PyTypeError::new_err(format!("radar.{name} must be a number"))
                })?;
                cfg.set_key(&name, x).py()?;
            }
        }
        cfg.validate().py()
    }
}

#[pymethods]
impl PyRadarConfig {
    #[new]
    #[pyo3(signature = (profile = "k2pi", **overrides))]
    fn new(profile: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut cfg = RadarConfig::profile(profile).py()?;
        Self::apply(&mut cfg, overrides)?;
        Ok(Self { inner: cfg })
    }

    /// Parses a TOML document with a `[radar]` table.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        Ok(Self {
            inner: RadarConfig::from_toml_str(text).py()?,
        })
    }

    /// A copy with some keys changed (validated).
    #[pyo3(signature = (**overrides))]
    fn replace(&self, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let mut cfg = self.inner.clone();
        Self::apply(&mut cfg, overrides)?;
        Ok(Self { inner: cfg })
    }

    /// The documented TOML `[radar]` table.
    fn to_toml(&self) -> String {
        self.inner.to_toml_string()
    }

    /// Every key and its value.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for name in RadarConfig::key_names() {
            if name == "receiver" {
                d.set_item(name, self.inner.receiver.as_str())?;
            } else if let Some(v) = self.inner.get_key(name) {
                if matches!(name, "samples_per_ramp" | "azimuths_per_revolution" | "adc_bits") {
                    d.set_item(name, v as i64)?;
                } else {
                    d.set_item(name, v)?;
                }
            }
        }
        Ok(d)
    }

    /// The names of all keys.
    #[staticmethod]
    fn keys() -> Vec<&'static str> {
        RadarConfig::key_names()
    }

    fn __getattr__(&self, py: Python<'_>, name: &str) -> PyResult<Py<PyAny>> {
        let d = self.to_dict(py)?;
        match d.get_item(name)? {
            Some(v) => Ok(v.unbind()),
            None => Err(PyAttributeError::new_err(format!(
                "RadarConfig has no attribute '{name}'"
            ))),
        }
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }

    fn __repr__(&self) -> String {
        format!(
            "RadarConfig(carrier_frequency_hz={}, sweep_bandwidth_hz={}, samples_per_ramp={}, azimuths_per_revolution={}, range_min_m={}, range_max_m={})",
            self.inner.carrier_frequency_hz,
            self.inner.sweep_bandwidth_hz,
            self.inner.samples_per_ramp,
            self.inner.azimuths_per_revolution,
            self.inner.range_min_m,
            self.inner.range_max_m
        )
    }

    /// λ = c/F0 (m).
    #[getter]
    fn wavelength_m(&self) -> f64 {
        self.inner.wavelength_m()
    }
    /// Beat frequency per metre, 2·S/c (Hz/m).
    #[getter]
    fn beat_hz_per_m(&self) -> f64 {
        self.inner.beat_hz_per_m()
    }
    /// Doppler per m/s, 2/λ (Hz per m/s).
    #[getter]
    fn doppler_hz_per_mps(&self) -> f64 {
        self.inner.doppler_hz_per_mps()
    }
    /// c / (2·S·Tobs) (m).
    #[getter]
    fn range_resolution_m(&self) -> f64 {
        self.inner.range_resolution_m()
    }
    /// Range at the highest unambiguous beat frequency (m).
    #[getter]
    fn max_unambiguous_range_m(&self) -> f64 {
        self.inner.max_unambiguous_range_m()
    }
    /// Time on one azimuth (s).
    #[getter]
    fn azimuth_dwell_s(&self) -> f64 {
        self.inner.azimuth_dwell_s()
    }
    /// Observation window of one ramp (s).
    #[getter]
    fn observation_window_s(&self) -> f64 {
        self.inner.observation_window_s()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRadarConfig>()
}
