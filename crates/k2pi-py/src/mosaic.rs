//! Bindings of `k2pi_core::mosaic` (the global radar map): argument conversion, GIL release
//! around the core call, error mapping. No algorithm here.

use k2pi_core::mosaic::{MapGrid, Mosaic};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::errors::IntoPyResult;
use crate::image_stage::{array_arg, pose_arg, slice};

/// Images mosaicked at their world poses, averaged in linear power (docs: `mosaic.rs`).
/// Row 0 of the map is its north edge; cell (i, j) is centred at
/// `(x_left_m + (j + ½)·cell_m, y_top_m − (i + ½)·cell_m)`.
#[pyclass(name = "Mosaic", module = "k2pi._core")]
#[derive(Debug)]
pub struct PyMosaic {
    inner: Mosaic,
}

#[pymethods]
impl PyMosaic {
    #[new]
    #[pyo3(signature = (width, height, cell_m, x_left_m, y_top_m))]
    fn new(width: usize, height: usize, cell_m: f64, x_left_m: f64, y_top_m: f64) -> PyResult<Self> {
        Ok(Self { inner: Mosaic::new(MapGrid { width, height, cell_m, x_left_m, y_top_m }).py()? })
    }

    /// Adds `image_db` (float32 (rows, cols), dB, NaN = empty; row 0 at the top, centred
    /// on the pose) placed by `world_from_image` (x_m, y_m, yaw_rad); a map cell takes the
    /// bilinear sample where its valid fraction exceeds `min_valid`. Returns the cells added.
    #[pyo3(signature = (image_db, image_cell_m, world_from_image, min_valid = 0.99))]
    fn add_image_db(&mut self, py: Python<'_>, image_db: &Bound<'_, PyAny>, image_cell_m: f64, world_from_image: &Bound<'_, PyAny>, min_valid: f64) -> PyResult<usize> {
        let arr = array_arg::<f32>(image_db, "image_db", "float32", 2)?;
        let (rows, cols) = (arr.shape()[0], arr.shape()[1]);
        let data = slice(&arr, "image_db")?;
        let pose = pose_arg(world_from_image, "world_from_image")?;
        let inner = &mut self.inner;
        py.detach(|| inner.add_image_db(data, rows, cols, image_cell_m, pose, min_valid)).py()
    }

    /// float32 (height, width): the mean in dB per cell, NaN where no image reached.
    fn mean_db<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let g = *self.inner.grid();
        let mut out = vec![0.0f32; g.cells()];
        py.detach(|| self.inner.mean_db_into(&mut out)).py()?;
        let arr = Array2::from_shape_vec((g.height, g.width), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// uint32 (height, width): how many images covered each cell.
    fn counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<u32>>> {
        let g = *self.inner.grid();
        let arr = Array2::from_shape_vec((g.height, g.width), self.inner.counts().to_vec()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// Images added so far.
    #[getter]
    fn images(&self) -> usize {
        self.inner.images()
    }

    /// `(height, width)` of the map.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.inner.grid().height, self.inner.grid().width)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyMosaic>()?;
    Ok(())
}
