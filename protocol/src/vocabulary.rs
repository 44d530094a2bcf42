//! Named vocabularies stated once: [`vocabulary!`](macro@crate::vocabulary) declares an enum with one spelling per value
//! and derives every table from it (`ALL`, `name()`, `Display`, `FromStr` with [`UnknownName`],
//! and, with the `clap` feature, `clap::ValueEnum`), as `ids.rs` does for identifiers.

/// A name that is not one of a vocabulary's, e.g. an unknown scoring rule in a config file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{given}` is not a {what}; expected one of {expected}")]
pub struct UnknownName {
    /// What kind of name was expected (`scoring rule`, `hold-out`).
    pub what: &'static str,
    /// What arrived.
    pub given: String,
    /// The valid names, comma-separated.
    pub expected: String,
}

impl UnknownName {
    /// The value among `all` whose `name` is `text`, or the error that lists every name.
    pub fn find<T: Copy>(
        what: &'static str,
        text: &str,
        all: impl IntoIterator<Item = T> + Clone,
        name: impl Fn(T) -> &'static str,
    ) -> Result<T, UnknownName> {
        all.clone()
            .into_iter()
            .find(|v| name(*v) == text)
            .ok_or_else(|| UnknownName {
                what,
                given: text.to_owned(),
                expected: all.into_iter().map(name).collect::<Vec<_>>().join(", "),
            })
    }
}

/// Declares a named vocabulary: an enum whose every value has one spelling.
///
/// `enum Name("what it is") { Variant => "spelling", Other = 1 => "other" (help = "one line") }`
/// (or `enum Name("what it is", serde)` for serde by name in human-readable formats and by
/// index in `ALL` in binary ones, as one byte: postcard's encoding of a derived unit enum):
/// generates the enum (attributes and discriminants as written), `ALL` (declaration order),
/// `name()` (the spelling: command line, config files, keys, metric labels, reports),
/// `describe()` (the `help` line, or empty), `Display` (the name), `FromStr` (the name, or an
/// [`UnknownName`] listing every name) and, with this crate's `clap` feature, `clap::ValueEnum`
/// (the name, its `help` shown by `--help`). Values must be `Copy + PartialEq`.
///
/// ```
/// sentinel_protocol::vocabulary! {
///     /// How a door is.
///     #[derive(Debug, Clone, Copy, PartialEq, Eq)]
///     pub enum Door("door state") {
///         /// Shut.
///         Closed => "closed",
///         /// Not shut.
///         Open => "open" (help = "anyone may pass"),
///     }
/// }
/// assert_eq!(Door::ALL, [Door::Closed, Door::Open]);
/// assert_eq!("open".parse::<Door>(), Ok(Door::Open));
/// assert_eq!(Door::Open.to_string(), "open");
/// let err = "ajar".parse::<Door>().unwrap_err();
/// assert_eq!(err.to_string(), "`ajar` is not a door state; expected one of closed, open");
/// ```
#[macro_export]
macro_rules! vocabulary {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident ($what:literal $(, $serde:ident)?) {
            $(
                $(#[$vmeta:meta])*
                $variant:ident $(= $disc:literal)? => $spelling:literal $((help = $help:literal))?
            ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis enum $name {
            $( $(#[$vmeta])* $variant $(= $disc)?, )+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: [$name; [$(stringify!($variant)),+].len()] = [$($name::$variant),+];

            /// Its one spelling: on the command line, in config files and keys, as a metric
            /// label and in reports.
            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $spelling,)+
                }
            }

            /// One line for `--help` (empty where the vocabulary gives none).
            pub const fn describe(self) -> &'static str {
                match self {
                    $($name::$variant => $crate::vocabulary!(@help $($help)?),)+
                }
            }
        }

        impl ::core::fmt::Display for $name {
            fn fmt(&self, f: &mut ::core::fmt::Formatter<'_>) -> ::core::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl ::core::str::FromStr for $name {
            type Err = $crate::UnknownName;

            fn from_str(text: &str) -> ::core::result::Result<Self, $crate::UnknownName> {
                $crate::UnknownName::find($what, text, Self::ALL, Self::name)
            }
        }

        $crate::__vocabulary_value_enum!($name);
        $( $crate::vocabulary!(@$serde $name $what); )?
    };
    (@serde $name:ident $what:literal) => {
        impl $crate::__serde::Serialize for $name {
            fn serialize<S: $crate::__serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                if serializer.is_human_readable() {
                    serializer.serialize_str(self.name())
                } else {
                    let index = Self::ALL.iter().position(|v| v == self).unwrap_or(0);
                    serializer.serialize_u8(index as u8)
                }
            }
        }

        impl<'de> $crate::__serde::Deserialize<'de> for $name {
            fn deserialize<D: $crate::__serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                use $crate::__serde::de::Error;
                if deserializer.is_human_readable() {
                    let text = <String as $crate::__serde::Deserialize>::deserialize(deserializer)?;
                    text.parse().map_err(D::Error::custom)
                } else {
                    let index = <u8 as $crate::__serde::Deserialize>::deserialize(deserializer)?;
                    Self::ALL.get(usize::from(index)).copied().ok_or_else(|| {
                        D::Error::custom(format!("unknown {} {index}", $what))
                    })
                }
            }
        }
    };
    (@help) => { "" };
    (@help $help:literal) => { $help };
}

/// The `clap::ValueEnum` of a [`vocabulary!`](macro@crate::vocabulary), with this crate's `clap` feature.
#[cfg(feature = "clap")]
#[doc(hidden)]
#[macro_export]
macro_rules! __vocabulary_value_enum {
    ($name:ident) => {
        impl $crate::__clap::ValueEnum for $name {
            fn value_variants<'a>() -> &'a [Self] {
                &Self::ALL
            }

            fn to_possible_value(&self) -> Option<$crate::__clap::builder::PossibleValue> {
                let value = $crate::__clap::builder::PossibleValue::new(self.name());
                Some(match self.describe() {
                    "" => value,
                    help => value.help(help),
                })
            }
        }
    };
}

/// Without the `clap` feature a vocabulary has no `clap::ValueEnum`.
#[cfg(not(feature = "clap"))]
#[doc(hidden)]
#[macro_export]
macro_rules! __vocabulary_value_enum {
    ($name:ident) => {};
}
