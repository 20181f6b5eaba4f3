//! The font every figure's text is drawn in, built into the binary: DejaVu
//! Sans, regular and bold (fonts/README.md), registered as plotters'
//! `sans-serif`. Plotters' `ab_glyph` feature draws only registered fonts,
//! so no figure needs a system font, fontconfig or freetype, and text comes
//! out the same on every machine.

use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

const FAMILY: &str = "sans-serif";
const FACES: [(&str, FontStyle, &[u8]); 2] = [
    (
        "DejaVuSans.ttf",
        FontStyle::Normal,
        include_bytes!("../fonts/DejaVuSans.ttf"),
    ),
    (
        "DejaVuSans-Bold.ttf",
        FontStyle::Bold,
        include_bytes!("../fonts/DejaVuSans-Bold.ttf"),
    ),
];

/// A built-in font file that is no font (a broken build).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the built-in font {0} cannot be read")]
pub struct FontError(&'static str);

/// Registers the faces, once per process; call it before drawing text.
pub fn register() -> Result<(), FontError> {
    static REGISTERED: OnceLock<Result<(), FontError>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            for (file, style, bytes) in FACES {
                register_font(FAMILY, style, bytes).map_err(|_| FontError(file))?;
            }
            Ok(())
        })
        .clone()
}

/// The title band a PNG figure opens with: its title in bold, the
/// subtitle below it in grey.
pub fn draw_title<DB: DrawingBackend>(
    band: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let bold = (FAMILY, 28)
        .into_font()
        .style(FontStyle::Bold)
        .color(&BLACK);
    band.draw_text(title, &bold, (20, 12))?;
    let grey = (FAMILY, 18).into_font().color(&RGBColor(60, 60, 60));
    band.draw_text(subtitle, &grey, (20, 52))
}

#[cfg(test)]
mod tests {
    use plotters::style::{FontDesc, FontFamily};

    use super::*;

    #[test]
    fn both_faces_load_and_bold_text_is_wider_than_regular() {
        register().expect("the built-in fonts load");
        let width = |style| {
            FontDesc::new(FontFamily::SansSerif, 20.0, style)
                .box_size("Stopping distance")
                .expect("the family is registered")
                .0
        };
        let (regular, bold) = (width(FontStyle::Normal), width(FontStyle::Bold));
        assert!(regular > 100, "{regular} px");
        assert!(bold > regular, "bold {bold} px, regular {regular} px");
    }
}
