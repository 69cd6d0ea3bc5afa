//! The dm_control suite XMLs, embedded at build time from `third_party/` (which
//! `deploy/setup.sh` fills from the dm_control wheel), so a built binary needs no files.

macro_rules! suite_file {
    ($name:literal) => {
        include_bytes!(concat!(env!("REED_DMC_SUITE_DIR"), "/", $name)).as_slice()
    };
}

pub const WALKER_XML: &[u8] = suite_file!("walker.xml");
pub const CHEETAH_XML: &[u8] = suite_file!("cheetah.xml");
pub const QUADRUPED_XML: &[u8] = suite_file!("quadruped.xml");

/// `dm_control.suite.common.ASSETS`: the includes every suite model refers to.
pub const COMMON: [(&str, &[u8]); 3] = [
    ("./common/materials.xml", suite_file!("common/materials.xml")),
    ("./common/skybox.xml", suite_file!("common/skybox.xml")),
    ("./common/visual.xml", suite_file!("common/visual.xml")),
];

/// An edit of an XML text: the byte range to replace and its replacement.
struct Edit {
    range: std::ops::Range<usize>,
    with: String,
}

/// Why dm_control's quadruped model could not be made from the suite's XML.
#[derive(Debug, thiserror::Error)]
pub enum ModelEditError {
    #[error("quadruped.xml is not UTF-8: {0}")]
    Utf8(#[from] std::str::Utf8Error),
    #[error("quadruped.xml: {0}")]
    Xml(#[from] roxmltree::Error),
    #[error("quadruped.xml has no <{tag} name=\"{name}\">")]
    Missing { tag: &'static str, name: &'static str },
    #[error("quadruped.xml: the floor geom has no size")]
    FloorSize,
}

fn find<'a, 'i>(
    doc: &'a roxmltree::Document<'i>,
    tag: &'static str,
    name: &'static str,
) -> Result<roxmltree::Node<'a, 'i>, ModelEditError> {
    doc.descendants()
        .find(|n| n.has_tag_name(tag) && n.attribute("name") == Some(name))
        .ok_or(ModelEditError::Missing { tag, name })
}

/// dm_control's `quadruped.make_model(floor_size, terrain=False, rangefinders=False,
/// walls_and_ball=False)`: set the floor size; remove the walls, the ball body (with its joint,
/// geom and light), the target site, the terrain geom and every rangefinder sensor.
pub fn quadruped_model(floor_size: f64) -> Result<String, ModelEditError> {
    let text = std::str::from_utf8(QUADRUPED_XML)?;
    let doc = roxmltree::Document::parse(text)?;
    let mut edits = Vec::new();
    let floor = find(&doc, "geom", "floor")?;
    let size = floor.attributes().find(|a| a.name() == "size").ok_or(ModelEditError::FloorSize)?;
    // Python formats the float with repr, e.g. 10.0 -> "10.0".
    edits.push(Edit { range: size.range_value(), with: format!("{floor_size:?} {floor_size:?} .5") });
    let mut remove = |n: roxmltree::Node| edits.push(Edit { range: n.range(), with: String::new() });
    for wall in ["wall_px", "wall_py", "wall_nx", "wall_ny"] {
        remove(find(&doc, "geom", wall)?);
    }
    remove(find(&doc, "body", "ball")?);
    remove(find(&doc, "site", "target")?);
    remove(find(&doc, "geom", "terrain")?);
    for rf in doc.descendants().filter(|n| n.has_tag_name("rangefinder")) {
        remove(rf);
    }
    edits.sort_by_key(|e| std::cmp::Reverse(e.range.start));
    let mut out = text.to_string();
    for e in edits {
        out.replace_range(e.range, &e.with);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn quadruped_edits_leave_no_removed_element() {
        let xml = super::quadruped_model(10.0).unwrap();
        for gone in [
            "wall_px",
            "wall_ny",
            "<body name=\"ball\"",
            "ball_root",
            "name=\"target\"",
            "name=\"terrain\" type",
            "<rangefinder",
        ] {
            assert!(!xml.contains(gone), "{gone} still present");
        }
        assert!(xml.contains("name=\"floor\" type=\"plane\" size=\"10.0 10.0 .5\""));
        // The rangefinder *sites* stay (dm_control removes only the sensors).
        assert!(xml.contains("name=\"rf_00\""));
    }
}
