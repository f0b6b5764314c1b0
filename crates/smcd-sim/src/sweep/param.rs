//! The parameters of a sweep protocol: their values, types and valid ranges, and a cell
//! (one full assignment of a protocol's parameters).
//!
//! A protocol declares each of its parameters once, as a [`ParamSpec`]: a name, a
//! [`ParamKind`] (integer, real or choice, with its range), its unit, its default and the
//! values the protocol's embedded default sweep takes. Every value that reaches a protocol
//! went through [`ParamSpec::coerce`], from the command line (strings), JSON (numbers and
//! strings) or Python alike, so a name and a range mean the same in every front end.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};
use smcd_core::{Error, Result};

/// One value of a parameter. Serialised as the bare JSON number or string (`64`, `0.5`,
/// `"measured"`); an integer parameter's value is always [`Value::Int`], a real one's
/// always [`Value::Float`] (written with a decimal point or an exponent), so a value reads
/// back as the variant it was written from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Value {
    /// An integer (counts, sizes).
    Int(i64),
    /// A real number (rates, probabilities, times); always finite.
    Float(f64),
    /// A name (a choice among a parameter's options).
    Text(String),
}

impl Value {
    /// The integer, if this is one.
    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(v) => Some(*v),
            _ => None,
        }
    }

    /// The real number, if this is one.
    pub fn as_float(&self) -> Option<f64> {
        match self {
            Value::Float(v) => Some(*v),
            _ => None,
        }
    }

    /// The name, if this is one.
    pub fn as_text(&self) -> Option<&str> {
        match self {
            Value::Text(v) => Some(v),
            _ => None,
        }
    }
}

impl fmt::Display for Value {
    /// `64`, `0.5`, `1e-5` (the shortest form that reads back), `measured`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Int(v) => write!(f, "{v}"),
            Value::Float(v) => write!(f, "{v:?}"),
            Value::Text(v) => f.write_str(v),
        }
    }
}

impl From<i64> for Value {
    fn from(v: i64) -> Self {
        Value::Int(v)
    }
}

impl From<f64> for Value {
    fn from(v: f64) -> Self {
        Value::Float(v)
    }
}

impl From<&str> for Value {
    fn from(v: &str) -> Self {
        Value::Text(v.to_string())
    }
}

/// The type and valid range of a parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamKind {
    /// An integer in `[min, max]`.
    Int {
        /// Smallest valid value.
        min: i64,
        /// Largest valid value.
        max: i64,
    },
    /// A finite real number between `min` and `max`, each end included or not.
    Float {
        /// Lower end.
        min: f64,
        /// Whether `min` itself is valid.
        min_inclusive: bool,
        /// Upper end.
        max: f64,
        /// Whether `max` itself is valid.
        max_inclusive: bool,
    },
    /// One of a list of names.
    Choice {
        /// The valid names.
        options: &'static [&'static str],
    },
}

impl ParamKind {
    /// `[min, max]` (both ends included).
    pub const fn closed(min: f64, max: f64) -> Self {
        ParamKind::Float {
            min,
            min_inclusive: true,
            max,
            max_inclusive: true,
        }
    }

    /// `(min, max]` (the lower end excluded).
    pub const fn open_closed(min: f64, max: f64) -> Self {
        ParamKind::Float {
            min,
            min_inclusive: false,
            max,
            max_inclusive: true,
        }
    }

    /// `[min, max)` (the upper end excluded).
    pub const fn closed_open(min: f64, max: f64) -> Self {
        ParamKind::Float {
            min,
            min_inclusive: true,
            max,
            max_inclusive: false,
        }
    }

    /// The range, as an error message or a help text writes it: `an integer in [1, 4096]`,
    /// `a number in [0, 1)`, `one of "measured", "predicted"`.
    pub fn describe(&self) -> String {
        match *self {
            ParamKind::Int { min, max } => format!("an integer in [{min}, {max}]"),
            ParamKind::Float {
                min,
                min_inclusive,
                max,
                max_inclusive,
            } => format!(
                "a number in {}{}, {}{}",
                if min_inclusive { '[' } else { '(' },
                Value::Float(min).to_string().trim_end_matches(".0"),
                Value::Float(max).to_string().trim_end_matches(".0"),
                if max_inclusive { ']' } else { ')' },
            ),
            ParamKind::Choice { options } => format!(
                "one of {}",
                options
                    .iter()
                    .map(|o| format!("{o:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
}

/// One parameter of a protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    /// Its name, as rows, JSON and Python write it (`flip_prob`); the command line writes
    /// it with hyphens (`--flip-prob`).
    pub name: &'static str,
    /// Other names it is accepted under (`hidden` for `latent`).
    pub aliases: &'static [&'static str],
    /// Type and valid range.
    pub kind: ParamKind,
    /// Its unit (`"s"`, `"rad/s"`), empty when it has none.
    pub unit: &'static str,
    /// What it is, in one sentence.
    pub doc: &'static str,
    /// Its value when it is not swept, as the command line writes it.
    pub default: &'static str,
    /// The values of the protocol's embedded default sweep (comma-separated), if it
    /// sweeps this parameter.
    pub sweep_default: Option<&'static str>,
}

impl ParamSpec {
    /// Whether `name` is this parameter's name or one of its aliases.
    pub fn answers_to(&self, name: &str) -> bool {
        self.name == name || self.aliases.contains(&name)
    }

    fn invalid(&self, reason: String) -> Error {
        Error::InvalidArgument {
            name: self.name,
            reason,
        }
    }

    /// `value` as a valid value of this parameter: an integer parameter takes an integer
    /// (or a string that parses as one), a real one a number (an integer converts) or a
    /// string that parses as one, a choice one of its names; then the range is checked.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming the parameter: `expected an integer, got "6.5"`,
    /// `must be a number in [0, 1), got 1.5`, `expected one of "measured", "predicted",
    /// got "m"`.
    pub fn coerce(&self, value: Value) -> Result<Value> {
        let value = match (self.kind, value) {
            (ParamKind::Int { .. }, Value::Int(v)) => Value::Int(v),
            (ParamKind::Int { .. }, Value::Text(s)) => Value::Int(
                s.trim()
                    .parse::<i64>()
                    .map_err(|_| self.invalid(format!("expected an integer, got {s:?}")))?,
            ),
            (ParamKind::Int { .. }, Value::Float(v)) => {
                return Err(self.invalid(format!("expected an integer, got {v:?}")));
            }
            (ParamKind::Float { .. }, Value::Float(v)) => Value::Float(v),
            (ParamKind::Float { .. }, Value::Int(v)) => Value::Float(v as f64),
            (ParamKind::Float { .. }, Value::Text(s)) => Value::Float(
                s.trim()
                    .parse::<f64>()
                    .map_err(|_| self.invalid(format!("expected a number, got {s:?}")))?,
            ),
            (ParamKind::Choice { options }, Value::Text(s)) => {
                if !options.contains(&s.as_str()) {
                    return Err(
                        self.invalid(format!("expected {}, got {s:?}", self.kind.describe()))
                    );
                }
                Value::Text(s)
            }
            (ParamKind::Choice { .. }, other) => {
                return Err(self.invalid(format!("expected {}, got {other}", self.kind.describe())));
            }
        };
        self.check(&value)?;
        Ok(value)
    }

    /// `Ok` if `value` has this parameter's type and lies in its range.
    pub fn check(&self, value: &Value) -> Result<()> {
        let ok = match (self.kind, value) {
            (ParamKind::Int { min, max }, Value::Int(v)) => (min..=max).contains(v),
            (
                ParamKind::Float {
                    min,
                    min_inclusive,
                    max,
                    max_inclusive,
                },
                Value::Float(v),
            ) => {
                v.is_finite()
                    && (if min_inclusive { *v >= min } else { *v > min })
                    && (if max_inclusive { *v <= max } else { *v < max })
            }
            (ParamKind::Choice { options }, Value::Text(s)) => options.contains(&s.as_str()),
            _ => false,
        };
        if ok {
            Ok(())
        } else {
            Err(self.invalid(format!("must be {}, got {value}", self.kind.describe())))
        }
    }

    /// The default value.
    ///
    /// # Panics
    /// If the declared default is not a valid value (a bug in the protocol's table; every
    /// protocol's table is tested).
    pub fn default_value(&self) -> Value {
        self.coerce(Value::Text(self.default.to_string()))
            .unwrap_or_else(|e| panic!("the default of {} is invalid: {e}", self.name))
    }

    /// The values of the embedded default sweep, if any.
    ///
    /// # Panics
    /// As [`ParamSpec::default_value`].
    pub fn sweep_default_values(&self) -> Option<Vec<Value>> {
        self.sweep_default.map(|list| {
            list.split(',')
                .map(|s| {
                    self.coerce(Value::Text(s.to_string())).unwrap_or_else(|e| {
                        panic!("the default sweep of {} is invalid: {e}", self.name)
                    })
                })
                .collect()
        })
    }
}

/// One cell of a sweep: a value for every parameter of its protocol (the swept ones and
/// the defaults of the others), by name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Cell {
    /// Parameter name → value.
    pub params: BTreeMap<String, Value>,
}

impl Cell {
    fn get(&self, name: &str) -> &Value {
        self.params
            .get(name)
            .unwrap_or_else(|| panic!("a cell of this protocol has no parameter {name:?}"))
    }

    /// The integer parameter `name` (a protocol reads only parameters it declared, so a
    /// missing or mistyped one is a bug and panics).
    pub fn int(&self, name: &str) -> i64 {
        self.get(name)
            .as_int()
            .unwrap_or_else(|| panic!("parameter {name:?} is not an integer"))
    }

    /// The integer parameter `name` as a count or size (declared ranges are `>= 0`).
    pub fn count(&self, name: &str) -> usize {
        usize::try_from(self.int(name)).unwrap_or_else(|_| panic!("parameter {name:?} is negative"))
    }

    /// The real parameter `name`.
    pub fn float(&self, name: &str) -> f64 {
        self.get(name)
            .as_float()
            .unwrap_or_else(|| panic!("parameter {name:?} is not a number"))
    }

    /// The choice parameter `name`.
    pub fn text(&self, name: &str) -> &str {
        self.get(name)
            .as_text()
            .unwrap_or_else(|| panic!("parameter {name:?} is not a name"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATE: ParamSpec = ParamSpec {
        name: "dropout",
        aliases: &[],
        kind: ParamKind::closed_open(0.0, 1.0),
        unit: "",
        doc: "training dropout rate",
        default: "0.5",
        sweep_default: Some("0.1,0.5"),
    };
    const WIDTH: ParamSpec = ParamSpec {
        name: "latent",
        aliases: &["hidden"],
        kind: ParamKind::Int { min: 1, max: 4096 },
        unit: "",
        doc: "hidden width",
        default: "64",
        sweep_default: None,
    };
    const FEEDBACK: ParamSpec = ParamSpec {
        name: "feedback",
        aliases: &[],
        kind: ParamKind::Choice {
            options: &["measured", "predicted"],
        },
        unit: "",
        doc: "feedback",
        default: "measured",
        sweep_default: None,
    };

    fn message(r: Result<Value>) -> String {
        r.unwrap_err().to_string()
    }

    #[test]
    fn values_are_coerced_to_the_parameter_type_and_checked() {
        assert_eq!(RATE.coerce(Value::Int(0)).unwrap(), Value::Float(0.0));
        assert_eq!(RATE.coerce("1e-1".into()).unwrap(), Value::Float(0.1));
        assert_eq!(WIDTH.coerce(" 256".into()).unwrap(), Value::Int(256));
        assert_eq!(
            message(RATE.coerce(Value::Float(1.0))),
            "invalid argument dropout: must be a number in [0, 1), got 1.0"
        );
        assert_eq!(
            message(RATE.coerce("NaN".into())),
            "invalid argument dropout: must be a number in [0, 1), got NaN"
        );
        assert_eq!(
            message(WIDTH.coerce("6.5".into())),
            "invalid argument latent: expected an integer, got \"6.5\""
        );
        assert_eq!(
            message(WIDTH.coerce(Value::Float(64.0))),
            "invalid argument latent: expected an integer, got 64.0"
        );
        assert_eq!(
            message(WIDTH.coerce(Value::Int(0))),
            "invalid argument latent: must be an integer in [1, 4096], got 0"
        );
        assert_eq!(
            message(FEEDBACK.coerce("m".into())),
            "invalid argument feedback: expected one of \"measured\", \"predicted\", got \"m\""
        );
        assert_eq!(
            message(FEEDBACK.coerce(Value::Int(1))),
            "invalid argument feedback: expected one of \"measured\", \"predicted\", got 1"
        );
        assert!(WIDTH.answers_to("hidden") && !WIDTH.answers_to("width"));
    }

    #[test]
    fn values_serialise_as_bare_json_and_read_back_as_their_variant() {
        let values = vec![
            Value::Int(64),
            Value::Float(1.0),
            Value::Float(1e-5),
            Value::Text("measured".into()),
        ];
        let text = serde_json::to_string(&values).unwrap();
        assert_eq!(text, r#"[64,1.0,0.00001,"measured"]"#);
        let back: Vec<Value> = serde_json::from_str(&text).unwrap();
        assert_eq!(back, values);
        assert_eq!(
            values.iter().map(ToString::to_string).collect::<Vec<_>>(),
            ["64", "1.0", "1e-5", "measured"]
        );
    }

    #[test]
    fn ranges_describe_their_ends() {
        assert_eq!(RATE.kind.describe(), "a number in [0, 1)");
        assert_eq!(
            ParamKind::open_closed(0.0, 0.5).describe(),
            "a number in (0, 0.5]"
        );
        assert_eq!(RATE.default_value(), Value::Float(0.5));
        assert_eq!(
            RATE.sweep_default_values().unwrap(),
            [Value::Float(0.1), Value::Float(0.5)]
        );
    }
}
