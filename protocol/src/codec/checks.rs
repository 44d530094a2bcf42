//! The invariant checks messages run in `validate` (on encode and on decode).

use super::limits::MAX_COUNTER;
use super::InvalidMessage;

/// Checks that every value of a float field is finite.
pub(crate) fn check_finite(field: &'static str, values: &[f32]) -> Result<(), InvalidMessage> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(InvalidMessage::NonFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// Checks that every value of a float field is finite and at most `bound` in magnitude.
pub(crate) fn check_plausible(
    field: &'static str,
    values: &[f32],
    bound: f32,
) -> Result<(), InvalidMessage> {
    check_finite(field, values)?;
    match values.iter().position(|v| v.abs() > bound) {
        Some(index) => Err(InvalidMessage::Implausible {
            field,
            index,
            value: values[index],
            bound,
        }),
        None => Ok(()),
    }
}

/// Checks that a wire counter (a sequence number, frame index or timestamp) stays at most
/// [`MAX_COUNTER`], so that the arithmetic receivers do on it
/// (a chunk's end, a window's span) cannot overflow.
pub(crate) fn check_counter(field: &'static str, value: u64) -> Result<(), InvalidMessage> {
    let max = MAX_COUNTER;
    if value <= max {
        Ok(())
    } else {
        Err(InvalidMessage::OutOfRange {
            field,
            detail: format!("{value}, expected at most {max} (2^62)"),
        })
    }
}

/// Checks a field's length.
pub(crate) fn check_len(
    field: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), InvalidMessage> {
    if expected == found {
        Ok(())
    } else {
        Err(InvalidMessage::LengthMismatch {
            field,
            expected,
            found,
        })
    }
}

/// Checks that a free-text field stays short: such text ends up in logs and events, and an
/// unbounded one would let a peer flood them.
pub(crate) fn check_text(
    field: &'static str,
    text: &str,
    max: usize,
) -> Result<(), InvalidMessage> {
    if text.len() <= max {
        Ok(())
    } else {
        Err(InvalidMessage::OutOfRange {
            field,
            detail: format!("{} bytes, at most {max} allowed", text.len()),
        })
    }
}
