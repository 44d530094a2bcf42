//! Metrics declared once: [`metric_set!`](crate::metric_set) turns one struct declaration, whose field docs are the
//! help texts, into the struct, its constructor and its registration.

use prometheus_client::registry::{Metric, Registry, Unit};

/// Declares a set of Prometheus metrics once.
///
/// Each field is one metric: its name is the metric's name (under the prefix and labels of the
/// registry it is registered in), its doc comment is the help text, its type the metric type
/// (a `Family<Labels, M>` carries its label set), an optional `#[unit(Seconds)]` its unit, and
/// an optional `= expr` its constructor (histograms take their buckets there; the default is
/// `Default::default()`). After the metrics, an optional `derived { .. }` block holds fields
/// that are not registered: handles computed from the metrics (`= |set| ..` receives the set
/// with its metrics built) or nested sets registered by their owner.
///
/// Generates the struct (`Debug`, `Clone`), `new()` (and `Default`) and
/// `register_in(&self, &mut Registry)`.
///
/// ```
/// use prometheus_client::metrics::counter::Counter;
/// use prometheus_client::metrics::histogram::Histogram;
///
/// sentinel_telemetry::metric_set! {
///     /// A worker's metrics.
///     pub struct WorkerMetrics {
///         /// Jobs done.
///         pub jobs: Counter,
///         /// Time one job took.
///         #[unit(Seconds)]
///         pub job_duration: Histogram = Histogram::new([0.1, 1.0]),
///     }
/// }
///
/// let metrics = WorkerMetrics::new();
/// let mut registry = prometheus_client::registry::Registry::with_prefix("demo");
/// metrics.register_in(&mut registry);
/// metrics.jobs.inc();
/// let text = sentinel_telemetry::render(&registry);
/// assert!(text.contains("# HELP demo_jobs Jobs done."));
/// assert!(text.contains("demo_job_duration_seconds_count 0"));
/// ```
#[macro_export]
macro_rules! metric_set {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[doc = $doc:literal])+
                $(#[unit($unit:ident)])?
                $fvis:vis $field:ident : $ty:ty $(= $init:expr)?
            ),+ $(,)?
        }
        $(
            derived {
                $(
                    $(#[doc = $ddoc:literal])+
                    $dvis:vis $dfield:ident : $dty:ty = $dinit:expr
                ),* $(,)?
            }
        )?
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone)]
        $vis struct $name {
            $( $(#[doc = $doc])+ $fvis $field: $ty, )+
            $($( $(#[doc = $ddoc])+ $dvis $dfield: $dty, )*)?
        }

        impl $name {
            /// Every metric of the set, at zero.
            #[allow(clippy::new_without_default)]
            pub fn new() -> Self {
                #[allow(unused_mut)]
                let mut set = Self {
                    $( $field: $crate::metric_set!(@init $($init)?), )+
                    $($( $dfield: ::core::default::Default::default(), )*)?
                };
                $($( set.$dfield = ($dinit)(&set); )*)?
                set
            }

            /// Registers every metric of the set in `registry`, each named as its field with
            /// its doc comment as help.
            pub fn register_in(&self, registry: &mut $crate::prometheus_client::registry::Registry) {
                $(
                    $crate::metrics::register_one(
                        registry,
                        stringify!($field),
                        &[$($doc),+],
                        $crate::metric_set!(@unit $($unit)?),
                        self.$field.clone(),
                    );
                )+
            }
        }

        impl ::core::default::Default for $name {
            fn default() -> Self {
                Self::new()
            }
        }
    };
    (@init) => { ::core::default::Default::default() };
    (@init $init:expr) => { $init };
    (@unit) => { None };
    (@unit $unit:ident) => { Some($crate::prometheus_client::registry::Unit::$unit) };
}

/// Registers one metric of a [`metric_set!`](crate::metric_set): its help is its doc comment's lines, joined, with
/// rustdoc's link and code marks left out.
pub fn register_one(
    registry: &mut Registry,
    name: &str,
    doc: &[&str],
    unit: Option<Unit>,
    metric: impl Metric,
) {
    let help = help_text(doc);
    match unit {
        Some(unit) => registry.register_with_unit(name, help, unit, metric),
        None => registry.register(name, help, metric),
    }
}

/// A doc comment's lines as one help text.
pub fn help_text(doc: &[&str]) -> String {
    let joined = doc
        .iter()
        .map(|line| line.trim())
        .filter(|line| !line.is_empty())
        .collect::<Vec<_>>()
        .join(" ");
    joined.replace(['`', '[', ']'], "")
}

#[cfg(test)]
mod tests {
    use prometheus_client::encoding::EncodeLabelSet;
    use prometheus_client::metrics::counter::Counter;
    use prometheus_client::metrics::family::Family;
    use prometheus_client::metrics::gauge::Gauge;

    #[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
    struct Reason {
        reason: &'static str,
    }

    crate::metric_set! {
        /// Test metrics.
        struct TestMetrics {
            /// Things refused, by reason
            /// ([`Reason`]).
            refused: Family<Reason, Counter>,
            /// The newest version.
            version: Gauge,
        }
        derived {
            /// The `late` series of `refused`, looked up once.
            late: Counter = |set: &TestMetrics| set.refused.get_or_create(&Reason { reason: "late" }).clone(),
        }
    }

    #[test]
    fn one_declaration_gives_names_help_labels_and_derived_handles() {
        let metrics = TestMetrics::new();
        let mut registry = prometheus_client::registry::Registry::with_prefix("t");
        metrics.register_in(&mut registry);
        metrics.late.inc();
        metrics.version.set(4);
        let text = crate::render(&registry);
        assert!(
            text.contains("# HELP t_refused Things refused, by reason (Reason)."),
            "{text}"
        );
        assert!(
            text.contains("t_refused_total{reason=\"late\"} 1"),
            "{text}"
        );
        assert!(text.contains("# TYPE t_version gauge"), "{text}");
        assert!(text.contains("t_version 4"), "{text}");
    }
}
