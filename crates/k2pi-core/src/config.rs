//! `RadarConfig`: every sensor parameter of `spec/radar-model.md`, with units in the
//! names, the "k2pi" profile as default, loadable from TOML and validated.
//!
//! Modulation convention (named once, never mixed): a triangular modulation is an up
//! ramp then a down ramp, each sweeping `sweep_bandwidth_hz` in `ramp_duration_s`, so the
//! sweep slope is `S = sweep_bandwidth_hz / ramp_duration_s` and a scatterer at range R
//! beats at `f_R = 2·S·R/c`. (The paper's `Fb = 2·ΔF·Fm·R/c` is the same thing with Fm
//! taken as the ramp rate 1/Tr.) Doppler: `f_D = 2·v_r/λ`, `v_r` > 0 moving away;
//! `f_up = f_R + f_D`, `f_down = f_R − f_D`.

use crate::error::{K2piError, Result};
use crate::physics::SPEED_OF_LIGHT_MPS;

/// How the receiver delivers the beat signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Receiver {
    /// Homodyne mixer with one real output (the K2Pi): real samples, spectrum up to fs/2.
    Real,
    /// IQ mixer: complex samples.
    Iq,
}

impl Receiver {
    /// The TOML spelling.
    pub fn as_str(&self) -> &'static str {
        match self {
            Receiver::Real => "real",
            Receiver::Iq => "iq",
        }
    }
}

/// Sensor description. Field names carry units; angles a person types are in degrees,
/// every derived quantity used by the code is SI / radians.
#[derive(Debug, Clone, PartialEq)]
pub struct RadarConfig {
    /// Carrier frequency F0 (Hz).
    pub carrier_frequency_hz: f64,
    /// Frequency excursion ΔF swept by one ramp (Hz).
    pub sweep_bandwidth_hz: f64,
    /// Duration of one ramp Tr (s); the triangle period is 2·Tr.
    pub ramp_duration_s: f64,
    /// Beat-signal sampling rate (Hz).
    pub sample_rate_hz: f64,
    /// Samples taken in the observation window of one ramp.
    pub samples_per_ramp: usize,
    /// Receiver type (real homodyne or IQ).
    pub receiver: Receiver,
    /// Transmitted power Pt (dBm).
    pub transmit_power_dbm: f64,
    /// Antenna gain G (dB), same antenna for transmit and receive.
    pub antenna_gain_db: f64,
    /// Horizontal 3 dB beamwidth (degrees); the paper gives none, 5° is assumed.
    pub beamwidth_3db_deg: f64,
    /// Azimuths per revolution (angular step = 360°/this).
    pub azimuths_per_revolution: usize,
    /// Antenna rotation rate (revolutions per second).
    pub rotation_rate_hz: f64,
    /// Near edge of the band-pass range gate (m).
    pub range_min_m: f64,
    /// Far edge of the band-pass range gate (m).
    pub range_max_m: f64,
    /// Antenna height above ground (m).
    pub mount_height_m: f64,
    /// Radar position in the vehicle frame, forward (m).
    pub mount_x_m: f64,
    /// Radar position in the vehicle frame, left (m).
    pub mount_y_m: f64,
    /// Receiver noise figure (dB).
    pub noise_figure_db: f64,
    /// ADC resolution (bits); samples are delivered as int16.
    pub adc_bits: u32,
    /// Gain staging: receiver gain is such that thermal noise is this many LSB rms at the ADC.
    pub adc_noise_rms_lsb: f64,
    /// Circulator leakage power referred to the antenna port (dBm), at near-zero beat frequency.
    pub leakage_power_dbm: f64,
}

impl Default for RadarConfig {
    fn default() -> Self {
        Self::k2pi()
    }
}

/// One entry of the key table: name, whether it is an integer, allowed range, doc.
struct Key {
    name: &'static str,
    kind: Kind,
    min: f64,
    max: f64,
    doc: &'static str,
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Float,
    Int,
    Receiver,
}

const KEYS: &[Key] = &[
    Key { name: "carrier_frequency_hz", kind: Kind::Float, min: 1e9, max: 3e11, doc: "carrier frequency F0" },
    Key { name: "sweep_bandwidth_hz", kind: Kind::Float, min: 1e6, max: 1e10, doc: "frequency excursion of one ramp" },
    Key { name: "ramp_duration_s", kind: Kind::Float, min: 1e-6, max: 1.0, doc: "duration of one ramp (triangle period = 2x)" },
    Key { name: "sample_rate_hz", kind: Kind::Float, min: 1e3, max: 1e10, doc: "beat-signal sampling rate" },
    Key { name: "samples_per_ramp", kind: Kind::Int, min: 16.0, max: 65536.0, doc: "samples in the observation window of one ramp" },
    Key { name: "receiver", kind: Kind::Receiver, min: 0.0, max: 0.0, doc: "\"real\" (homodyne, one output) or \"iq\"" },
    Key { name: "transmit_power_dbm", kind: Kind::Float, min: -40.0, max: 50.0, doc: "transmitted power Pt" },
    Key { name: "antenna_gain_db", kind: Kind::Float, min: 0.0, max: 60.0, doc: "antenna gain G (monostatic)" },
    Key { name: "beamwidth_3db_deg", kind: Kind::Float, min: 0.1, max: 90.0, doc: "horizontal 3 dB beamwidth" },
    Key { name: "azimuths_per_revolution", kind: Kind::Int, min: 8.0, max: 20000.0, doc: "azimuths per antenna revolution" },
    Key { name: "rotation_rate_hz", kind: Kind::Float, min: 0.01, max: 50.0, doc: "antenna revolutions per second" },
    Key { name: "range_min_m", kind: Kind::Float, min: 0.0, max: 10000.0, doc: "near edge of the range gate" },
    Key { name: "range_max_m", kind: Kind::Float, min: 0.1, max: 10000.0, doc: "far edge of the range gate" },
    Key { name: "mount_height_m", kind: Kind::Float, min: 0.0, max: 50.0, doc: "antenna height above ground" },
    Key { name: "mount_x_m", kind: Kind::Float, min: -20.0, max: 20.0, doc: "radar position in the vehicle frame, forward" },
    Key { name: "mount_y_m", kind: Kind::Float, min: -20.0, max: 20.0, doc: "radar position in the vehicle frame, left" },
    Key { name: "noise_figure_db", kind: Kind::Float, min: 0.0, max: 40.0, doc: "receiver noise figure" },
    Key { name: "adc_bits", kind: Kind::Int, min: 8.0, max: 16.0, doc: "ADC resolution; samples are int16" },
    Key { name: "adc_noise_rms_lsb", kind: Kind::Float, min: 0.01, max: 4096.0, doc: "thermal noise at the ADC, LSB rms (gain staging)" },
    Key { name: "leakage_power_dbm", kind: Kind::Float, min: -300.0, max: 20.0, doc: "circulator leakage referred to the antenna port" },
];

impl RadarConfig {
    /// The "k2pi" profile: the paper's Table 1 completed by `spec/radar-model.md`.
    pub fn k2pi() -> Self {
        Self {
            carrier_frequency_hz: 24.0e9,
            sweep_bandwidth_hz: 150.0e6,
            ramp_duration_s: 1.0e-3,
            sample_rate_hz: 512.0e3,
            samples_per_ramp: 512,
            receiver: Receiver::Real,
            transmit_power_dbm: 20.0,
            antenna_gain_db: 20.0,
            beamwidth_3db_deg: 5.0,
            azimuths_per_revolution: 360,
            rotation_rate_hz: 1.0,
            range_min_m: 3.0,
            range_max_m: 100.0,
            mount_height_m: 3.0,
            mount_x_m: 0.0,
            mount_y_m: 0.0,
            noise_figure_db: 8.0,
            adc_bits: 12,
            adc_noise_rms_lsb: 1.5,
            leakage_power_dbm: -55.0,
        }
    }

    /// A named profile: `"k2pi"` (default).
    pub fn profile(name: &str) -> Result<Self> {
        match name {
            "k2pi" => Ok(Self::k2pi()),
            other => Err(K2piError::invalid(
                "profile",
                format!("unknown profile '{other}'; known profiles: k2pi"),
            )),
        }
    }

    /// The names of every configuration key, in documentation order.
    pub fn key_names() -> Vec<&'static str> {
        KEYS.iter().map(|k| k.name).collect()
    }

    /// Wavelength λ = c / F0 (m).
    pub fn wavelength_m(&self) -> f64 {
        SPEED_OF_LIGHT_MPS / self.carrier_frequency_hz
    }

    /// Sweep slope S = ΔF / Tr (Hz/s).
    pub fn sweep_slope_hz_per_s(&self) -> f64 {
        self.sweep_bandwidth_hz / self.ramp_duration_s
    }

    /// Beat frequency per metre of range, 2·S/c (Hz/m).
    pub fn beat_hz_per_m(&self) -> f64 {
        2.0 * self.sweep_slope_hz_per_s() / SPEED_OF_LIGHT_MPS
    }

    /// Range of a (Doppler-free) beat frequency (m).
    pub fn range_of_beat_m(&self, beat_hz: f64) -> f64 {
        beat_hz / self.beat_hz_per_m()
    }

    /// Doppler shift per m/s of radial velocity, 2/λ (Hz per m/s).
    pub fn doppler_hz_per_mps(&self) -> f64 {
        2.0 / self.wavelength_m()
    }

    /// Range resolution of the swept band actually observed, c / (2·S·Tobs) (m).
    pub fn range_resolution_m(&self) -> f64 {
        SPEED_OF_LIGHT_MPS / (2.0 * self.sweep_slope_hz_per_s() * self.observation_window_s())
    }

    /// Observation window Tobs = samples_per_ramp / sample_rate_hz (s).
    pub fn observation_window_s(&self) -> f64 {
        self.samples_per_ramp as f64 / self.sample_rate_hz
    }

    /// Range at the Nyquist frequency fs/2 (real receiver) or fs (IQ; negative beats alias) (m).
    pub fn max_unambiguous_range_m(&self) -> f64 {
        let f_max = match self.receiver {
            Receiver::Real => self.sample_rate_hz / 2.0,
            Receiver::Iq => self.sample_rate_hz,
        };
        self.range_of_beat_m(f_max)
    }

    /// Time the antenna spends on one azimuth (s).
    pub fn azimuth_dwell_s(&self) -> f64 {
        1.0 / (self.rotation_rate_hz * self.azimuths_per_revolution as f64)
    }

    /// Angular step between azimuths (rad).
    pub fn azimuth_step_rad(&self) -> f64 {
        std::f64::consts::TAU / self.azimuths_per_revolution as f64
    }

    /// 3 dB beamwidth (rad).
    pub fn beamwidth_3db_rad(&self) -> f64 {
        self.beamwidth_3db_deg.to_radians()
    }

    /// Checks every range and every cross-parameter constraint.
    pub fn validate(&self) -> Result<()> {
        for key in KEYS {
            if key.kind == Kind::Receiver {
                continue;
            }
            let v = self.get(key.name);
            if !v.is_finite() || v < key.min || v > key.max {
                return Err(K2piError::out_of_range(
                    format!("radar.{}", key.name),
                    v,
                    format!("{} must be in [{}, {}]", key.doc, key.min, key.max),
                ));
            }
        }
        if self.observation_window_s() > self.ramp_duration_s * (1.0 + 1e-9) {
            return Err(K2piError::out_of_range(
                "radar.samples_per_ramp",
                self.samples_per_ramp,
                format!(
                    "samples_per_ramp / sample_rate_hz ({:.6} s) must not exceed ramp_duration_s ({} s)",
                    self.observation_window_s(),
                    self.ramp_duration_s
                ),
            ));
        }
        if self.range_min_m >= self.range_max_m {
            return Err(K2piError::out_of_range(
                "radar.range_min_m",
                self.range_min_m,
                format!("must be below range_max_m = {}", self.range_max_m),
            ));
        }
        let r_max = self.max_unambiguous_range_m();
        if self.range_max_m > r_max {
            return Err(K2piError::out_of_range(
                "radar.range_max_m",
                self.range_max_m,
                format!("must not exceed the unambiguous range {r_max:.3} m set by the sample rate"),
            ));
        }
        if 2.0 * self.ramp_duration_s > self.azimuth_dwell_s() * (1.0 + 1e-9) {
            return Err(K2piError::out_of_range(
                "radar.rotation_rate_hz",
                self.rotation_rate_hz,
                format!(
                    "the azimuth dwell ({:.6} s) must hold an up and a down ramp (2 x {} s)",
                    self.azimuth_dwell_s(),
                    self.ramp_duration_s
                ),
            ));
        }
        Ok(())
    }

    /// The numeric value of a key (`receiver` and unknown names give `None`).
    pub fn get_key(&self, name: &str) -> Option<f64> {
        let v = self.get(name);
        if v.is_nan() { None } else { Some(v) }
    }

    fn get(&self, name: &str) -> f64 {
        match name {
            "carrier_frequency_hz" => self.carrier_frequency_hz,
            "sweep_bandwidth_hz" => self.sweep_bandwidth_hz,
            "ramp_duration_s" => self.ramp_duration_s,
            "sample_rate_hz" => self.sample_rate_hz,
            "samples_per_ramp" => self.samples_per_ramp as f64,
            "transmit_power_dbm" => self.transmit_power_dbm,
            "antenna_gain_db" => self.antenna_gain_db,
            "beamwidth_3db_deg" => self.beamwidth_3db_deg,
            "azimuths_per_revolution" => self.azimuths_per_revolution as f64,
            "rotation_rate_hz" => self.rotation_rate_hz,
            "range_min_m" => self.range_min_m,
            "range_max_m" => self.range_max_m,
            "mount_height_m" => self.mount_height_m,
            "mount_x_m" => self.mount_x_m,
            "mount_y_m" => self.mount_y_m,
            "noise_figure_db" => self.noise_figure_db,
            "adc_bits" => self.adc_bits as f64,
            "adc_noise_rms_lsb" => self.adc_noise_rms_lsb,
            "leakage_power_dbm" => self.leakage_power_dbm,
            _ => f64::NAN,
        }
    }

    fn set(&mut self, name: &str, v: f64) {
        match name {
            "carrier_frequency_hz" => self.carrier_frequency_hz = v,
            "sweep_bandwidth_hz" => self.sweep_bandwidth_hz = v,
            "ramp_duration_s" => self.ramp_duration_s = v,
            "sample_rate_hz" => self.sample_rate_hz = v,
            "samples_per_ramp" => self.samples_per_ramp = v as usize,
            "transmit_power_dbm" => self.transmit_power_dbm = v,
            "antenna_gain_db" => self.antenna_gain_db = v,
            "beamwidth_3db_deg" => self.beamwidth_3db_deg = v,
            "azimuths_per_revolution" => self.azimuths_per_revolution = v as usize,
            "rotation_rate_hz" => self.rotation_rate_hz = v,
            "range_min_m" => self.range_min_m = v,
            "range_max_m" => self.range_max_m = v,
            "mount_height_m" => self.mount_height_m = v,
            "mount_x_m" => self.mount_x_m = v,
            "mount_y_m" => self.mount_y_m = v,
            "noise_figure_db" => self.noise_figure_db = v,
            "adc_bits" => self.adc_bits = v as u32,
            "adc_noise_rms_lsb" => self.adc_noise_rms_lsb = v,
            "leakage_power_dbm" => self.leakage_power_dbm = v,
            _ => {}
        }
    }

    /// Sets one key from a number, checking its type and range (but not the
    /// cross-parameter constraints: call [`RadarConfig::validate`] after the last one).
    pub fn set_key(&mut self, name: &str, value: f64) -> Result<()> {
        let key = KEYS.iter().find(|k| k.name == name).ok_or_else(|| K2piError::UnknownKey {
            section: "[radar]".into(),
            key: name.into(),
            allowed: Self::key_names().join(", "),
        })?;
        match key.kind {
            Kind::Receiver => {
                return Err(K2piError::Parse {
                    what: "radar.receiver".into(),
                    message: "expected the string \"real\" or \"iq\"".into(),
                });
            }
            Kind::Int if value.fract() != 0.0 => {
                return Err(K2piError::Parse {
                    what: format!("radar.{name}"),
                    message: format!("expected an integer, got {value}"),
                });
            }
            _ => {}
        }
        if !value.is_finite() || value < key.min || value > key.max {
            return Err(K2piError::out_of_range(
                format!("radar.{name}"),
                value,
                format!("{} must be in [{}, {}]", key.doc, key.min, key.max),
            ));
        }
        self.set(name, value);
        Ok(())
    }

    /// Parses a TOML document with a `[radar]` table (other tables are ignored, so one
    /// file can hold the configuration of every stage). Keys not given keep the value of
    /// `profile = "..."` inside the table (default "k2pi"). Unknown keys are errors.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| K2piError::Parse {
            what: "radar configuration TOML".into(),
            message: e.to_string(),
        })?;
        let Some(radar) = doc.get("radar") else {
            return Err(K2piError::Parse {
                what: "radar configuration TOML".into(),
                message: "no [radar] table".into(),
            });
        };
        let table = radar.as_table().ok_or_else(|| K2piError::Parse {
            what: "radar".into(),
            message: "expected a table".into(),
        })?;
        let mut cfg = match table.get("profile") {
            None => Self::k2pi(),
            Some(toml::Value::String(p)) => Self::profile(p)?,
            Some(_) => {
                return Err(K2piError::Parse {
                    what: "radar.profile".into(),
                    message: "expected a string".into(),
                });
            }
        };
        for (name, value) in table {
            if name == "profile" {
                continue;
            }
            if name == "receiver" {
                cfg.receiver = match value.as_str() {
                    Some("real") => Receiver::Real,
                    Some("iq") => Receiver::Iq,
                    _ => {
                        return Err(K2piError::Parse {
                            what: "radar.receiver".into(),
                            message: format!("expected \"real\" or \"iq\", got {value}"),
                        });
                    }
                };
                continue;
            }
            let number = match value {
                toml::Value::Integer(i) => *i as f64,
                toml::Value::Float(f) => *f,
                other => {
                    if KEYS.iter().any(|k| k.name == name) {
                        return Err(K2piError::Parse {
                            what: format!("radar.{name}"),
                            message: format!("expected a number, got {other}"),
                        });
                    }
                    f64::NAN // unknown key: reported by set_key below
                }
            };
            cfg.set_key(name, number)?;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration as a documented TOML `[radar]` table (what `k2pi dump-config` prints).
    pub fn to_toml_string(&self) -> String {
        let mut out = String::from("[radar]\n");
        for key in KEYS {
            let value = match key.kind {
                Kind::Receiver => format!("\"{}\"", self.receiver.as_str()),
                Kind::Int => format!("{}", self.get(key.name) as i64),
                Kind::Float => format_float(self.get(key.name)),
            };
            out.push_str(&format!("# {}\n{} = {}\n", key.doc, key.name, value));
        }
        out
    }
}

fn format_float(v: f64) -> String {
    // TOML floats must carry a '.' or an exponent; `{:?}` gives e.g. "24000000000.0".
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("nan") {
        s
    } else {
        format!("{s}.0")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k2pi_profile_is_valid_and_matches_spec() {
        let c = RadarConfig::k2pi();
        c.validate().unwrap();
        assert!((c.beat_hz_per_m() - 1000.7).abs() < 0.1);
        assert!((c.range_resolution_m() - 1.0).abs() < 1e-3);
        assert!((c.wavelength_m() - 0.012491).abs() < 1e-5);
        assert!((c.max_unambiguous_range_m() - 255.8).abs() < 0.1);
    }

    #[test]
    fn toml_round_trip() {
        let c = RadarConfig::k2pi();
        let back = RadarConfig::from_toml_str(&c.to_toml_string()).unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn unknown_key_is_named() {
        let err = RadarConfig::from_toml_str("[radar]\ncarrier_freq = 1.0\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("carrier_freq") && msg.contains("carrier_frequency_hz"), "{msg}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let err = RadarConfig::from_toml_str("[radar]\nbeamwidth_3db_deg = 500\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("beamwidth_3db_deg") && msg.contains("[0.1, 90]"), "{msg}");
    }

    #[test]
    fn cross_constraints() {
        let err = RadarConfig::from_toml_str("[radar]\nrange_max_m = 300\n").unwrap_err();
        assert!(err.to_string().contains("unambiguous"), "{err}");
        let err = RadarConfig::from_toml_str("[radar]\nsamples_per_ramp = 1024\n").unwrap_err();
        assert!(err.to_string().contains("samples_per_ramp"), "{err}");
        let err = RadarConfig::from_toml_str("[radar]\nsamples_per_ramp = 1.5\n").unwrap_err();
        assert!(err.to_string().contains("integer"), "{err}");
    }
}
