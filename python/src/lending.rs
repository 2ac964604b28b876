//! Observation arrays lent to numpy without a copy, their memory pooled for later steps.

use super::*;

/// Buffers of released observation arrays, kept for later steps.
pub(crate) type Pool = Arc<Mutex<Vec<Vec<f32>>>>;

/// Buffers a pool keeps at most (two observation arrays per step).
pub(crate) const POOL_DEPTH: usize = 4;

/// The memory of one observation array lent to numpy (the array's base object). When numpy
/// lets go of the array, the buffer goes back to its pool for a later step instead of back to
/// the OS: fresh pages fault on every write, which made a step at E = 4096 2.5x slower. A
/// buffer is only reused once no Python object refers to it.
#[pyclass(module = "uav_marl._core", frozen)]
pub(crate) struct LentBuffer {
    data: Vec<f32>,
    pool: Pool,
}

impl Drop for LentBuffer {
    fn drop(&mut self) {
        let mut pool = self.pool.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if pool.len() < POOL_DEPTH {
            pool.push(std::mem::take(&mut self.data));
        }
    }
}

/// `data` as a numpy array `[e, n, d]` whose memory returns to `pool` when it is released.
pub(crate) fn lend<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    (e, n, d): (usize, usize, usize),
    pool: &Pool,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    assert_eq!(data.len(), e * n * d, "a lent buffer holds [E, N, D] values");
    let owner = Bound::new(py, LentBuffer { data, pool: Arc::clone(pool) })?;
    let view = ArrayView3::from_shape((e, n, d), owner.get().data.as_slice()).expect("sized above");
    // SAFETY: the buffer lives in `owner`, which becomes the array's base object and is never
    // changed while it lives (a frozen class: the Vec is neither written nor reallocated until
    // `owner` drops, after the array).
    Ok(unsafe { PyArray3::borrow_from_array(&view, owner.clone().into_any()) })
}

/// A buffer from `pool` (or a new one) of `len` values, for the kernel to overwrite.
pub(crate) fn reuse(pool: &Pool, len: usize) -> Vec<f32> {
    let mut pool = pool.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    match pool.iter().position(|b| b.len() == len) {
        Some(i) => pool.swap_remove(i),
        None => vec![0.0; len],
    }
}
