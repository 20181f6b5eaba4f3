//! Escaping and number formatting: every value the page shows goes through
//! here, so that user text cannot become markup and the same number always
//! prints the same way.

/// `s` safe as HTML text and as a quoted attribute value.
pub(crate) fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A relative path as an `href`: every byte but unreserved ones and `/`
/// percent-encoded, so that a `#`, `?`, space or `:` in a name stays part of
/// the path (and no name can turn into a scheme such as `javascript:`).
pub(crate) fn href(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~' | b'/') {
            out.push(char::from(b));
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// `v` with `decimals`, or `–` when there is none.
pub(crate) fn num(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) => format!("{v:.decimals$}"),
        None => "–".to_owned(),
    }
}

/// `v` with a sign, or `–`.
pub(crate) fn signed(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) => format!("{v:+.decimals$}"),
        None => "–".to_owned(),
    }
}

/// A slip (a fraction) as %, or `–`.
pub(crate) fn slip_pct(v: Option<f64>) -> String {
    num(v.map(|s| s * 100.0), 1)
}

/// The anchor of a run's row: by index, so that it needs no escaping.
pub(crate) fn anchor(index: usize) -> String {
    format!("run-{index}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markup_characters_are_escaped_for_text_and_attributes() {
        assert_eq!(
            esc(r#"<a href="x">'&'</a>"#),
            "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;"
        );
    }

    #[test]
    fn an_href_keeps_a_relative_path_and_encodes_what_would_end_it() {
        assert_eq!(
            href("runs/0001-abs_stop-dry.png"),
            "runs/0001-abs_stop-dry.png"
        );
        assert_eq!(href("runs/a b#c?d:e\"<"), "runs/a%20b%23c%3Fd%3Ae%22%3C");
        assert_eq!(href("javascript:alert(1)"), "javascript%3Aalert%281%29");
    }

    #[test]
    fn missing_numbers_print_as_a_dash() {
        assert_eq!(num(None, 2), "–");
        assert_eq!(num(Some(36.5612), 2), "36.56");
        assert_eq!(signed(Some(1.26), 1), "+1.3");
        assert_eq!(slip_pct(Some(0.164)), "16.4");
    }
}
