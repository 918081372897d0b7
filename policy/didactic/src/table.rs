//! The numbers of a figure as rows of a table (printed by `lfd figures`).

use std::fmt;

/// One number of a figure: what it is, its value and its unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What the number is.
    pub quantity: String,
    /// Its value.
    pub value: f64,
    /// Its unit ("" for counts and ratios).
    pub unit: &'static str,
}

impl Row {
    /// A row.
    pub fn new(quantity: impl Into<String>, value: f64, unit: &'static str) -> Self {
        Self {
            quantity: quantity.into(),
            value,
            unit,
        }
    }
}

/// A figure's rows under its title.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// The figure's title.
    pub title: String,
    /// Its numbers.
    pub rows: Vec<Row>,
}

impl fmt::Display for Table {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.title)?;
        let w = self
            .rows
            .iter()
            .map(|r| r.quantity.len())
            .max()
            .unwrap_or(0);
        for r in &self.rows {
            let v = if r.value.fract() == 0.0 && r.value.abs() < 1e9 {
                format!("{:.0}", r.value)
            } else {
                format!("{:.3}", r.value)
            };
            writeln!(f, "  {:<w$}  {:>10} {}", r.quantity, v, r.unit)?;
        }
        Ok(())
    }
}
