//! The one printer every subcommand uses: aligned text tables whose headers carry the units, the
//! same tables as Markdown for pasting into reports, and JSON (pretty, or one object per line
//! for JSON-lines output) through serde_json.

use faultmargin::Error;
use serde::Serialize;

/// How a column's cells line up: text to the left, numbers to the right.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Align {
    Left,
    Right,
}

/// A table built row by row and rendered once, so each column is as wide as its widest cell.
#[derive(Clone, Debug)]
pub struct Table {
    headers: Vec<(String, Align)>,
    rows: Vec<Row>,
    indent: usize,
}

#[derive(Clone, Debug)]
enum Row {
    Cells(Vec<String>),
    /// A line of its own in place of the cells (why a row has no figures); no column's width.
    Note(String),
}

impl Table {
    /// A table with these column headers (units in the header: `"P^b_fail (Pa)"`).
    pub fn new(headers: &[(&str, Align)]) -> Table {
        Table {
            headers: headers.iter().map(|(h, a)| (h.to_string(), *a)).collect(),
            rows: Vec::new(),
            indent: 0,
        }
    }

    /// Indents every line by `spaces` (a table under a summary line).
    pub fn indent(mut self, spaces: usize) -> Table {
        self.indent = spaces;
        self
    }

    /// Adds a row; a row shorter than the header leaves its last cells empty.
    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(Row::Cells(cells));
    }

    /// Adds a line that stands in for a row's cells (why a row has no figures).
    pub fn note(&mut self, text: String) {
        self.rows.push(Row::Note(text));
    }

    fn cell_rows(&self) -> impl Iterator<Item = &Vec<String>> {
        self.rows.iter().filter_map(|r| match r {
            Row::Cells(c) => Some(c),
            Row::Note(_) => None,
        })
    }

    fn widths(&self) -> Vec<usize> {
        self.headers
            .iter()
            .enumerate()
            .map(|(k, (h, _))| {
                self.cell_rows()
                    .filter_map(|r| r.get(k))
                    .map(|c| c.chars().count())
                    .chain([h.chars().count()])
                    .max()
                    .unwrap_or(0)
            })
            .collect()
    }

    /// The table as aligned text, two spaces between columns, one line per row.
    pub fn render(&self) -> String {
        let widths = self.widths();
        let pad = " ".repeat(self.indent);
        let line = |cells: &mut dyn Iterator<Item = &str>| {
            let parts: Vec<String> = cells
                .zip(&self.headers)
                .zip(&widths)
                .map(|((c, (_, align)), &w)| match align {
                    Align::Left => format!("{c:<w$}"),
                    Align::Right => format!("{c:>w$}"),
                })
                .collect();
            format!("{pad}{}\n", parts.join("  ").trim_end())
        };
        let mut out = line(&mut self.headers.iter().map(|(h, _)| h.as_str()));
        for r in &self.rows {
            match r {
                Row::Cells(r) => out.push_str(&line(
                    &mut (0..self.headers.len()).map(|k| r.get(k).map_or("", String::as_str)),
                )),
                Row::Note(text) => out.push_str(&format!("{pad}{text}\n")),
            }
        }
        out
    }

    /// The table as a Markdown (GitHub) table, numbers right-aligned.
    pub fn markdown(&self) -> String {
        let cells = |r: &mut dyn Iterator<Item = &str>| {
            format!("| {} |\n", r.collect::<Vec<_>>().join(" | "))
        };
        let mut out = cells(&mut self.headers.iter().map(|(h, _)| h.as_str()));
        let rule: Vec<&str> = self
            .headers
            .iter()
            .map(|(_, a)| match a {
                Align::Left => "---",
                Align::Right => "---:",
            })
            .collect();
        out.push_str(&format!("|{}|\n", rule.join("|")));
        for r in &self.rows {
            match r {
                Row::Cells(r) => out.push_str(&cells(
                    &mut (0..self.headers.len()).map(|k| r.get(k).map_or("", String::as_str)),
                )),
                Row::Note(text) => out.push_str(&cells(&mut std::iter::once(text.as_str()))),
            }
        }
        out
    }

    /// Prints the aligned text on stdout.
    pub fn print(&self) {
        print!("{}", self.render());
    }

    /// Prints the Markdown on stdout.
    pub fn print_markdown(&self) {
        print!("{}", self.markdown());
    }
}

fn serialise(result: serde_json::Result<String>) -> Result<String, Error> {
    result.map_err(|e| Error::Output {
        path: "stdout".into(),
        message: e.to_string(),
    })
}

/// Prints one value as pretty JSON on stdout.
pub fn json<T: Serialize + ?Sized>(value: &T) -> Result<(), Error> {
    println!("{}", serialise(serde_json::to_string_pretty(value))?);
    Ok(())
}

/// Prints one value as one line of JSON on stdout (JSON-lines output: a row per line).
pub fn json_line<T: Serialize + ?Sized>(value: &T) -> Result<(), Error> {
    println!("{}", serialise(serde_json::to_string(value))?);
    Ok(())
}

/// A cell for an optional value: the formatted value, or an en dash where there is none.
pub fn opt(value: Option<f64>, format: impl Fn(f64) -> String) -> String {
    value.map_or_else(|| "–".to_string(), format)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_as_wide_as_their_widest_cell_and_numbers_align_right() {
        let mut t = Table::new(&[("rung", Align::Left), ("P (Pa)", Align::Right)]);
        t.row(vec!["closed-form".into(), "1.5".into()]);
        t.row(vec!["fd".into(), "12345.25".into()]);
        let text = t.render();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "rung           P (Pa)");
        assert_eq!(lines[1], "closed-form       1.5");
        assert_eq!(lines[2], "fd           12345.25");
    }

    #[test]
    fn widths_count_characters_not_bytes() {
        let mut t = Table::new(&[("σn", Align::Right), ("x", Align::Left)]).indent(2);
        t.row(vec!["0.3".into()]);
        assert_eq!(t.render(), "   σn  x\n  0.3\n");
    }

    #[test]
    fn a_note_takes_a_line_of_its_own_and_no_column_width() {
        let mut t = Table::new(&[("rung", Align::Left), ("P (Pa)", Align::Right)]);
        t.row(vec!["fd".into(), "1.0".into()]);
        t.note("porosity n/a: needs [packing.table]".into());
        assert_eq!(
            t.render(),
            "rung  P (Pa)\nfd       1.0\nporosity n/a: needs [packing.table]\n"
        );
    }

    #[test]
    fn markdown_marks_numeric_columns_right_aligned() {
        let mut t = Table::new(&[("case", Align::Left), ("time (s)", Align::Right)]);
        t.row(vec!["a".into(), "2".into()]);
        assert_eq!(t.markdown(), "| case | time (s) |\n|---|---:|\n| a | 2 |\n");
    }
}
