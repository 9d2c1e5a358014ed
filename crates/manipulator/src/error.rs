//! What is wrong with a plant's parameters or a fault schedule: the field, its value and the
//! rule it breaks, for messages that name the field (a scenario file prefixes its table).

use core::fmt;

/// `field` has `value`, which breaks `rule`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantError {
    /// The field's name, as in a scenario file.
    pub field: &'static str,
    /// The offending value.
    pub value: f64,
    /// What it must satisfy, e.g. "must be > 0".
    pub rule: &'static str,
}

impl fmt::Display for PlantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {} {}", self.field, self.value, self.rule)
    }
}

impl core::error::Error for PlantError {}

/// Ok when `ok` holds and `value` is finite, else the error naming `field`.
pub(crate) fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    rule: &'static str,
) -> Result<(), PlantError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(PlantError { field, value, rule })
    }
}
