//! Quantities typed by an operator: pressure rates (`40kPa/min`, `0.5 kPa/s`, `3333`) and
//! pressures (`31kPa`, `0.31sn` = 0.31 σn). Everything is converted to SI (Pa, Pa/s) here, once,
//! at the edge, so the rest of the program never sees a unit string. And the one way a wall
//! clock time is written for an operator: ISO 8601 UTC ([`iso8601_utc`]), never raw epoch seconds.

use thiserror::Error;

/// A unit string that could not be read.
#[derive(Debug, Error, PartialEq)]
pub enum UnitError {
    #[error(
        "cannot read {what} `{input}`: {reason}. Examples: {examples}",
        examples = examples(what)
    )]
    Unreadable {
        what: &'static str,
        input: String,
        reason: String,
    },
}

impl UnitError {
    /// A quantity the user typed that cannot be read.
    pub fn is_input_error(&self) -> bool {
        true
    }
}

fn examples(what: &str) -> &'static str {
    if what == "rate" {
        "`3333` (Pa/s), `40kPa/min`, `0.5 kPa/s`, `2 MPa/h`"
    } else {
        "`31000` (Pa), `31kPa`, `0.031 MPa`, `0.31sn` (fraction of the normal stress)"
    }
}

fn unreadable(what: &'static str, input: &str, reason: impl Into<String>) -> UnitError {
    UnitError::Unreadable {
        what,
        input: input.to_string(),
        reason: reason.into(),
    }
}

/// Splits `"40 kPa/min"` into the number and the (trimmed) unit text.
fn split_number(input: &str) -> Option<(f64, &str)> {
    let s = input.trim();
    let end = s
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit()
                || c == '.'
                || c == '+'
                || c == '-'
                || ((c == 'e' || c == 'E')
                    && s[i + 1..]
                        .starts_with(|n: char| n.is_ascii_digit() || n == '-' || n == '+')))
        })
        .map_or(s.len(), |(i, _)| i);
    let value: f64 = s[..end].parse().ok()?;
    Some((value, s[end..].trim()))
}

fn pressure_factor(unit: &str) -> Option<f64> {
    match unit {
        "" | "Pa" | "pa" => Some(1.0),
        "kPa" | "kpa" => Some(1e3),
        "MPa" | "mpa" => Some(1e6),
        "GPa" | "gpa" => Some(1e9),
        "bar" => Some(1e5),
        _ => None,
    }
}

fn time_factor_s(unit: &str) -> Option<f64> {
    match unit {
        "s" | "sec" => Some(1.0),
        "min" => Some(60.0),
        "h" | "hr" => Some(3600.0),
        _ => None,
    }
}

/// Reads a pressure rate; a bare number is Pa/s. Returns Pa/s, finite and positive.
pub fn parse_rate_pa_s(input: &str) -> Result<f64, UnitError> {
    let (value, unit) =
        split_number(input).ok_or_else(|| unreadable("rate", input, "no leading number"))?;
    let factor = if unit.is_empty() {
        1.0
    } else {
        let (p, t) = unit
            .split_once('/')
            .ok_or_else(|| unreadable("rate", input, "a rate unit needs a `/`, as in kPa/min"))?;
        let p = pressure_factor(p.trim()).ok_or_else(|| {
            unreadable(
                "rate",
                input,
                format!("unknown pressure unit `{}`", p.trim()),
            )
        })?;
        let t = time_factor_s(t.trim()).ok_or_else(|| {
            unreadable("rate", input, format!("unknown time unit `{}`", t.trim()))
        })?;
        p / t
    };
    let rate = value * factor;
    if !rate.is_finite() || rate <= 0.0 {
        return Err(unreadable(
            "rate",
            input,
            "a rate must be finite and > 0 Pa/s",
        ));
    }
    Ok(rate)
}

/// Reads a comma-separated list of rates; a unit on the last entry applies to bare numbers
/// before it (`20,40,100,200kPa/min`).
pub fn parse_rate_list_pa_s(input: &str) -> Result<Vec<f64>, UnitError> {
    let parts: Vec<&str> = input.split(',').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(unreadable("rate", input, "empty entry in the list"));
    }
    let shared_unit = parts
        .last()
        .and_then(|p| split_number(p))
        .map(|(_, u)| u.to_string())
        .unwrap_or_default();
    parts
        .iter()
        .map(|p| match split_number(p) {
            Some((_, "")) if !shared_unit.is_empty() => {
                parse_rate_pa_s(&format!("{p}{shared_unit}"))
            }
            _ => parse_rate_pa_s(p),
        })
        .collect()
}

/// A pressure as typed: absolute in Pa, or a fraction of the scene's normal stress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PressureInput {
    Pa(f64),
    FractionOfNormalStress(f64),
}

impl PressureInput {
    /// Pa, given the normal stress that `sn` refers to.
    pub fn to_pa(self, normal_stress_pa: f64) -> f64 {
        match self {
            PressureInput::Pa(p) => p,
            PressureInput::FractionOfNormalStress(f) => f * normal_stress_pa,
        }
    }
}

/// Reads a pressure: a bare number is Pa; `kPa`, `MPa`, `bar`; `sn` or `σn` is a fraction of σn.
pub fn parse_pressure(input: &str) -> Result<PressureInput, UnitError> {
    let (value, unit) =
        split_number(input).ok_or_else(|| unreadable("pressure", input, "no leading number"))?;
    if !value.is_finite() {
        return Err(unreadable("pressure", input, "must be finite"));
    }
    if matches!(unit, "sn" | "σn" | "sigma_n") {
        return Ok(PressureInput::FractionOfNormalStress(value));
    }
    let factor = pressure_factor(unit)
        .ok_or_else(|| unreadable("pressure", input, format!("unknown pressure unit `{unit}`")))?;
    Ok(PressureInput::Pa(value * factor))
}

/// Days since 1970-01-01 to the proleptic Gregorian (year, month, day) (H. Hinnant's
/// `civil_from_days`, exact for every day an i64 holds).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// A time given as seconds since the Unix epoch, written ISO 8601 UTC to the millisecond
/// (`2026-12-24T13:47:00.701Z`); a time that is not finite is written as such.
pub fn iso8601_utc(epoch_s: f64) -> String {
    if !epoch_s.is_finite() {
        return format!("{epoch_s} (not a time)");
    }
    let ms_total = (epoch_s * 1e3).round() as i64;
    let (days, ms_of_day) = (
        ms_total.div_euclid(86_400_000),
        ms_total.rem_euclid(86_400_000),
    );
    let (y, mo, d) = civil_from_days(days);
    let (h, rest) = (ms_of_day / 3_600_000, ms_of_day % 3_600_000);
    let (mi, rest) = (rest / 60_000, rest % 60_000);
    let (s, ms) = (rest / 1000, rest % 1000);
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{ms:03}Z")
}

/// `text` with every wall-clock stamp written as epoch seconds (`1798104420.701345031 s`: ten
/// or more digits, a fraction, then " s") rewritten ISO 8601 UTC; other numbers are left alone.
/// For messages recorded before they spoke ISO 8601.
pub fn epoch_stamps_as_iso(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(start) = rest.find(|c: char| c.is_ascii_digit()) {
        let (before, from) = rest.split_at(start);
        out.push_str(before);
        let int_len = from
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(from.len());
        let frac_len = from[int_len..]
            .strip_prefix('.')
            .map(|f| 1 + f.find(|c: char| !c.is_ascii_digit()).unwrap_or(f.len()))
            .unwrap_or(0);
        let number = &from[..int_len + frac_len];
        let after = &from[int_len + frac_len..];
        let glued = out.ends_with(|c: char| c.is_ascii_alphanumeric() || c == '.' || c == '-');
        match (after.strip_prefix(" s"), number.parse::<f64>()) {
            (Some(tail), Ok(t))
                if int_len >= 10
                    && frac_len > 1
                    && !glued
                    && !tail.starts_with(char::is_alphanumeric) =>
            {
                out.push_str(&iso8601_utc(t));
                rest = tail;
            }
            _ => {
                out.push_str(number);
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_stamps_in_text_become_iso() {
        assert_eq!(
            epoch_stamps_as_iso("stale input since 1798104420.701345031 s; hold"),
            "stale input since 2026-12-24T09:27:00.701Z; hold"
        );
        // Pressures, durations and short numbers stay as they are.
        for keep in [
            "margin of 28571 Pa",
            "fails in 58.7 s",
            "run 1798119453-844",
            "3 s",
        ] {
            assert_eq!(epoch_stamps_as_iso(keep), keep);
        }
    }

    #[test]
    fn iso_times_are_utc_calendar_dates() {
        assert_eq!(iso8601_utc(0.0), "1970-01-01T00:00:00.000Z");
        // 2000-02-29 (a leap day in a century leap year) 12:34:56.789.
        assert_eq!(iso8601_utc(951_827_696.789), "2000-02-29T12:34:56.789Z");
        assert_eq!(
            iso8601_utc(1_798_104_420.701_345),
            "2026-12-24T09:27:00.701Z"
        );
        assert_eq!(iso8601_utc(-1.0), "1969-12-31T23:59:59.000Z");
        assert!(iso8601_utc(f64::NAN).contains("not a time"));
    }

    #[test]
    fn rates_with_units() {
        assert_eq!(parse_rate_pa_s("3333").unwrap(), 3333.0);
        assert!((parse_rate_pa_s("40kPa/min").unwrap() - 40e3 / 60.0).abs() < 1e-12);
        assert!((parse_rate_pa_s("0.5 kPa/s").unwrap() - 500.0).abs() < 1e-12);
        assert!((parse_rate_pa_s("2 MPa / h").unwrap() - 2e6 / 3600.0).abs() < 1e-9);
        assert!((parse_rate_pa_s("1e3Pa/s").unwrap() - 1e3).abs() < 1e-12);
    }

    #[test]
    fn bad_rates_are_errors() {
        for bad in [
            "",
            "fast",
            "-5",
            "0",
            "40 kPa",
            "40 psi/min",
            "40kPa/day",
            "nan",
            "inf",
        ] {
            assert!(parse_rate_pa_s(bad).is_err(), "{bad} should be rejected");
        }
    }

    #[test]
    fn rate_lists_share_the_last_unit() {
        let r = parse_rate_list_pa_s("20,40,100,200kPa/min").unwrap();
        let want: Vec<f64> = [20.0, 40.0, 100.0, 200.0]
            .iter()
            .map(|k| k * 1e3 / 60.0)
            .collect();
        for (a, b) in r.iter().zip(&want) {
            assert!((a - b).abs() < 1e-9);
        }
        assert!(parse_rate_list_pa_s("20,,40").is_err());
    }

    #[test]
    fn pressures() {
        assert_eq!(parse_pressure("31kPa").unwrap(), PressureInput::Pa(31e3));
        assert_eq!(
            parse_pressure("0.31sn").unwrap(),
            PressureInput::FractionOfNormalStress(0.31)
        );
        assert_eq!(parse_pressure("0.31 σn").unwrap().to_pa(1e5), 0.31 * 1e5);
        assert!(parse_pressure("31 psi").is_err());
        assert!(parse_pressure("inf").is_err());
    }
}
