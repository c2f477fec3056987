//! Physical constants shared by the simulator and the processing chain.

/// Speed of light in vacuum (m/s). Air's refractive index (~1.0003) is neglected.
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;

/// Boltzmann constant (J/K).
pub const BOLTZMANN_J_PER_K: f64 = 1.380_649e-23;

/// Reference noise temperature (K) for noise figures.
pub const REFERENCE_TEMPERATURE_K: f64 = 290.0;

/// Converts a power in dBm to watts.
pub fn dbm_to_w(p_dbm: f64) -> f64 {
    10f64.powf((p_dbm - 30.0) / 10.0)
}

/// Converts a power in watts to dBm.
pub fn w_to_dbm(p_w: f64) -> f64 {
    10.0 * p_w.log10() + 30.0
}

/// Converts decibels to a linear power ratio.
pub fn db_to_linear(x_db: f64) -> f64 {
    10f64.powf(x_db / 10.0)
}
