//! A setting outside its range, the one error every config section's check returns (the
//! sections live in their own modules; the config file's errors wrap this one).

/// A setting outside its range: which one, and the rule it breaks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{setting} {rule}")]
pub struct InvalidSetting {
    /// Where the setting sits, as the config file spells it (`triggers.cycle_s`).
    pub setting: String,
    /// The rule it breaks, with the value found where that helps (`must be above 1 s`).
    pub rule: String,
}

impl InvalidSetting {
    /// The same error for a setting one table further in (`[shadow.robots.arm-09]`).
    pub fn within(self, table: &str) -> InvalidSetting {
        InvalidSetting {
            setting: format!("{table} {}", self.setting),
            rule: self.rule,
        }
    }
}

/// `Ok` when `holds`, else the [`InvalidSetting`] of `setting` and its `rule`.
pub fn check(
    holds: bool,
    setting: &str,
    rule: impl FnOnce() -> String,
) -> Result<(), InvalidSetting> {
    if holds {
        Ok(())
    } else {
        Err(InvalidSetting {
            setting: setting.to_owned(),
            rule: rule(),
        })
    }
}
