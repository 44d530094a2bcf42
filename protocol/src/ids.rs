//! Validated identifiers for fleets and robots.
//!
//! Both end up as single chunks of Zenoh key expressions (`sentinel/v1/<fleet>/<robot>/...`), so a
//! value that contained `/` would silently move a robot into another part of the key space, and
//! `*`, `$`, `?` or `#` would turn a publication into a wildcard. They are therefore parsed once,
//! here, and carried as newtypes afterwards.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Longest identifier we accept, in bytes. Long enough for hostnames and serial numbers, short
/// enough that ids stay cheap as metric labels and key-expression chunks.
pub const MAX_ID_LEN: usize = 64;

/// Why a string is not a valid fleet or robot id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    /// The id is the empty string.
    #[error("{kind} id is empty")]
    Empty {
        /// "fleet" or "robot".
        kind: &'static str,
    },
    /// The id is longer than [`MAX_ID_LEN`].
    #[error("{kind} id is {len} bytes long, at most {MAX_ID_LEN} are allowed")]
    TooLong {
        /// "fleet" or "robot".
        kind: &'static str,
        /// Length of the rejected id in bytes.
        len: usize,
    },
    /// The id contains a character that is not allowed.
    #[error(
        "{kind} id {id:?} has {found:?} at byte {position}: only ASCII letters, digits, '-' and '_' are allowed"
    )]
    InvalidChar {
        /// "fleet" or "robot".
        kind: &'static str,
        /// The rejected id.
        id: String,
        /// The first offending character.
        found: char,
        /// Its byte offset.
        position: usize,
    },
}

fn validate(kind: &'static str, id: &str) -> Result<(), IdError> {
    if id.is_empty() {
        return Err(IdError::Empty { kind });
    }
    if id.len() > MAX_ID_LEN {
        return Err(IdError::TooLong {
            kind,
            len: id.len(),
        });
    }
    // A whitelist rather than a blacklist of Zenoh's special characters: ids also become file
    // names (model store), metric label values and systemd instance names.
    if let Some((position, found)) = id
        .char_indices()
        .find(|&(_, c)| !(c.is_ascii_alphanumeric() || c == '-' || c == '_'))
    {
        return Err(IdError::InvalidChar {
            kind,
            id: id.to_owned(),
            found,
            position,
        });
    }
    Ok(())
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $kind:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            /// Parses and validates an id.
            pub fn new(id: impl Into<String>) -> Result<Self, IdError> {
                let id = id.into();
                validate($kind, &id)?;
                Ok(Self(id))
            }

            /// The id as a string slice.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

id_type!(
    /// A fleet name: one chunk of the key space, shared by the agents and trainers of one fleet.
    FleetId,
    "fleet"
);
id_type!(
    /// A robot id, unique within its fleet.
    RobotId,
    "robot"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_plain_ids() {
        for id in ["arm-01", "A", "cell_3-robot_12", &"x".repeat(MAX_ID_LEN)] {
            assert_eq!(RobotId::new(id).unwrap().as_str(), id);
        }
    }

    #[test]
    fn rejects_key_expression_syntax_with_the_offending_char() {
        for (id, bad, pos) in [
            ("a/b", '/', 1),
            ("*", '*', 0),
            ("arm**", '*', 3),
            ("$*", '$', 0),
            ("a?b", '?', 1),
            ("a#", '#', 1),
            ("a b", ' ', 1),
            ("é", 'é', 0),
        ] {
            match RobotId::new(id) {
                Err(IdError::InvalidChar {
                    found, position, ..
                }) => {
                    assert_eq!((found, position), (bad, pos), "{id}");
                }
                other => panic!("{id}: expected InvalidChar, got {other:?}"),
            }
        }
    }

    #[test]
    fn rejects_empty_and_too_long() {
        assert_eq!(FleetId::new(""), Err(IdError::Empty { kind: "fleet" }));
        assert!(matches!(
            RobotId::new("x".repeat(MAX_ID_LEN + 1)),
            Err(IdError::TooLong { len: 65, .. })
        ));
    }

    #[test]
    fn error_message_names_the_problem() {
        let msg = RobotId::new("arm/7").unwrap_err().to_string();
        assert!(msg.contains("'/'") && msg.contains("byte 3"), "{msg}");
    }
}
