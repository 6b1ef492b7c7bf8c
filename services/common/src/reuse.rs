//! Reusing the allocation of a vector of borrowed items from tick to tick.
//!
//! A stage loop builds, every tick, vectors of references into that tick's
//! messages (`Vec<&TrackList>`, `Vec<(&Cpm, &TruthLabels)>`, ...). Such a
//! vector cannot be kept across ticks as it is (its references die with
//! the tick), but its allocation can: [`RefBuf`] keeps an empty vector with
//! its capacity, [`RefBuf::take`] hands it out with the lifetime of the
//! tick, [`RefBuf::put`] takes it back emptied. [`recycle`] is the
//! conversion underneath; both allocate nothing (the standard library's
//! in-place `collect` of a vector into one of the same element layout
//! keeps its buffer; checked by the stage crates' allocation tests).
//!
//! ```
//! use v2x_common::reuse::RefBuf;
//! let mut buf: RefBuf<&'static str> = RefBuf::default();
//! for tick in 0..3 {
//!     let words = format!("tick {tick}");
//!     let mut v: Vec<&str> = buf.take();
//!     v.extend(words.split(' '));
//!     assert_eq!(v.len(), 2);
//!     buf.put(v);
//! }
//! ```

/// `v` emptied, with its allocation, as a vector of another element type of
/// the same size and alignment (typically the same references with another
/// lifetime). Allocates nothing when the layouts agree (asserted in debug
/// builds); otherwise it returns a new empty vector.
pub fn recycle<T, U>(mut v: Vec<T>) -> Vec<U> {
    debug_assert!(
        size_of::<T>() == size_of::<U>() && align_of::<T>() == align_of::<U>(),
        "recycle between layouts"
    );
    v.clear();
    v.into_iter().map(|_| unreachable!("emptied")).collect()
}

/// The kept allocation of a vector whose items borrow (`T` is the item
/// with its borrows `'static`, e.g. `&'static TrackList`), see the module
/// documentation.
#[derive(Debug)]
pub struct RefBuf<T>(Vec<T>);

impl<T> Default for RefBuf<T> {
    fn default() -> Self {
        RefBuf(Vec::new())
    }
}

impl<T> RefBuf<T> {
    /// The kept vector, empty, for items `U` of the same layout as `T`
    /// (`T` with shorter borrows).
    pub fn take<U>(&mut self) -> Vec<U> {
        recycle(std::mem::take(&mut self.0))
    }

    /// Keeps the allocation of `v` (its items are dropped).
    pub fn put<U>(&mut self, v: Vec<U>) {
        self.0 = recycle(v);
    }

    /// The kept capacity.
    pub fn capacity(&self) -> usize {
        self.0.capacity()
    }
}
