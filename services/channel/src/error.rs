//! Errors of the channel stage: one enum for configuration and model
//! construction ([`ChannelError`]).

/// Why a channel configuration or model could not be built. Every variant
/// names the key, the value found and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChannelError {
    /// A numeric value is outside its allowed range.
    #[error("{key} = {value} is out of range: expected {expected}")]
    OutOfRange {
        /// Configuration key, e.g. `channel.gnss.sigma_m`.
        key: &'static str,
        /// The value found.
        value: f64,
        /// What is allowed, e.g. "a finite value >= 0".
        expected: &'static str,
    },
}

/// Checks `value` with `ok`, else returns [`ChannelError::OutOfRange`].
pub(crate) fn check(
    key: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), ChannelError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ChannelError::OutOfRange {
            key,
            value,
            expected,
        })
    }
}
