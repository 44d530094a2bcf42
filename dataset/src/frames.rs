//! [`Frames`]: one recording's frames of a model's inputs, in memory.

/// Frames of `N` reconstructed and `C` context channels, frame-major: frame 0's `N + C` values
/// (reconstructed first, as [`sentinel_protocol::InputChannels`] orders them), then frame 1's.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frames {
    n_reconstructed: usize,
    n_context: usize,
    values: Vec<f32>,
}

impl Frames {
    /// No frames yet, `n_reconstructed + n_context` values per frame.
    pub fn new(n_reconstructed: usize, n_context: usize) -> Frames {
        Frames {
            n_reconstructed,
            n_context,
            values: Vec::new(),
        }
    }

    /// Frames from frame-major `values`; `None` unless they hold whole frames.
    pub fn from_values(
        n_reconstructed: usize,
        n_context: usize,
        values: Vec<f32>,
    ) -> Option<Frames> {
        let width = n_reconstructed + n_context;
        (width > 0 && values.len().is_multiple_of(width)).then_some(Frames {
            n_reconstructed,
            n_context,
            values,
        })
    }

    /// Torque-only frames (no context) from fixed-size rows.
    pub fn from_rows<const W: usize>(rows: &[[f32; W]]) -> Frames {
        Frames {
            n_reconstructed: W,
            n_context: 0,
            values: rows.iter().flatten().copied().collect(),
        }
    }

    /// Appends one frame of [`Frames::width`] values.
    ///
    /// # Panics
    /// If `frame` has another length (a caller's bug: every producer knows its width).
    pub fn push(&mut self, frame: &[f32]) {
        assert_eq!(frame.len(), self.width(), "frame width");
        self.values.extend_from_slice(frame);
    }

    /// Reconstructed channels `N` per frame.
    pub fn n_reconstructed(&self) -> usize {
        self.n_reconstructed
    }

    /// Context channels `C` per frame.
    pub fn n_context(&self) -> usize {
        self.n_context
    }

    /// Values per frame, `N + C`.
    pub fn width(&self) -> usize {
        self.n_reconstructed + self.n_context
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.values.len() / self.width().max(1)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Frame `i`, all `N + C` values.
    pub fn frame(&self, i: usize) -> &[f32] {
        let w = self.width();
        &self.values[i * w..(i + 1) * w]
    }

    /// Frame `i`'s reconstructed values.
    pub fn reconstructed(&self, i: usize) -> &[f32] {
        &self.frame(i)[..self.n_reconstructed]
    }

    /// Frame `i`'s context values.
    pub fn context(&self, i: usize) -> &[f32] {
        &self.frame(i)[self.n_reconstructed..]
    }

    /// Every frame in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[f32]> {
        self.values.chunks_exact(self.width().max(1))
    }

    /// All values, frame-major.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The same frames without their context: what a torque-only model reads.
    pub fn without_context(&self) -> Frames {
        let mut out = Frames::new(self.n_reconstructed, 0);
        for i in 0..self.len() {
            out.values.extend_from_slice(self.reconstructed(i));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_split_into_reconstructed_and_context() {
        let mut f = Frames::new(2, 1);
        f.push(&[1.0, 2.0, 9.0]);
        f.push(&[3.0, 4.0, 8.0]);
        assert_eq!(f.len(), 2);
        assert_eq!(f.reconstructed(1), &[3.0, 4.0]);
        assert_eq!(f.context(0), &[9.0]);
        assert_eq!(f.without_context().values(), &[1.0, 2.0, 3.0, 4.0]);
        assert!(Frames::from_values(2, 1, vec![0.0; 4]).is_none());
    }
}
