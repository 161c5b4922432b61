//! The reference of our MAVLink messages and commands in `docs/mavlink.md`, rendered from
//! `dialects/mavarm.xml` (a test keeps the document in step with the XML).
//!
//! The XML is read with a small reader made for the MAVLink definition format (elements,
//! attributes, text and the five predefined entities; no DTD, no CDATA): enough for the file we
//! write ourselves, and no parser dependency.

use std::collections::HashMap;

/// The document that holds the reference, from the repository's root.
pub const DOC: &str = "docs/mavlink.md";
pub const DOC_BEGIN: &str = "<!-- dialect:begin (generated from dialects/mavarm.xml) -->";
pub const DOC_END: &str = "<!-- dialect:end -->";

/// `doc` with what stands between the markers `begin` and `end` replaced by `body`; `None`
/// if a marker is missing.
pub fn between_markers(doc: &str, begin: &str, end: &str, body: &str) -> Option<String> {
    let b = doc.find(begin)? + begin.len();
    let e = doc[b..].find(end)? + b;
    Some(format!("{}\n{}{}", &doc[..b], body, &doc[e..]))
}

/// The dialect's source, as built into the library.
pub const MAVARM_XML: &str = include_str!("../../dialects/mavarm.xml");

#[derive(Debug, Default, Clone, PartialEq)]
struct Element {
    name: String,
    attrs: HashMap<String, String>,
    text: String,
    children: Vec<Element>,
}

impl Element {
    fn attr(&self, k: &str) -> &str {
        self.attrs.get(k).map_or("", String::as_str)
    }

    fn all<'a>(&'a self, name: &'a str) -> impl Iterator<Item = &'a Element> + 'a {
        self.children.iter().filter(move |c| c.name == name)
    }

    fn child_text(&self, name: &str) -> String {
        self.all(name)
            .next()
            .map(|e| e.text.trim().to_owned())
            .unwrap_or_default()
    }
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

/// Where the definition file stops being one this reader takes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum XmlError {
    #[error("{0}")]
    Malformed(&'static str),
    #[error("</{close}> closes <{open}>")]
    Mismatched { close: String, open: String },
    #[error("</{0}> closes the document")]
    ClosesDocument(String),
    #[error("attribute {attr} of <{element}> is not closed")]
    UnclosedAttribute { attr: String, element: String },
}

/// Parse the document into its root element.
fn parse(xml: &str) -> Result<Element, XmlError> {
    let mut stack: Vec<Element> = vec![Element::default()];
    let mut rest = xml;
    while let Some(lt) = rest.find('<') {
        let text = &rest[..lt];
        if let Some(top) = stack.last_mut() {
            top.text.push_str(&unescape(text));
        }
        rest = &rest[lt..];
        if let Some(r) = rest.strip_prefix("<!--") {
            let end = r
                .find("-->")
                .ok_or(XmlError::Malformed("an unterminated comment"))?;
            rest = &r[end + 3..];
            continue;
        }
        if let Some(r) = rest.strip_prefix("<?") {
            let end = r
                .find("?>")
                .ok_or(XmlError::Malformed("an unterminated declaration"))?;
            rest = &r[end + 2..];
            continue;
        }
        let gt = rest
            .find('>')
            .ok_or(XmlError::Malformed("an unterminated tag"))?;
        let tag = &rest[1..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let done = stack
                .pop()
                .ok_or(XmlError::Malformed("a closing tag without an opening one"))?;
            if done.name != name.trim() {
                return Err(XmlError::Mismatched {
                    close: name.trim().to_owned(),
                    open: done.name,
                });
            }
            stack
                .last_mut()
                .ok_or_else(|| XmlError::ClosesDocument(name.to_owned()))?
                .children
                .push(done);
            continue;
        }
        let (tag, empty) = match tag.strip_suffix('/') {
            Some(t) => (t, true),
            None => (tag, false),
        };
        let mut el = Element::default();
        let (name, mut attrs) = tag.split_once(char::is_whitespace).unwrap_or((tag, ""));
        el.name = name.to_owned();
        loop {
            attrs = attrs.trim_start();
            let Some((k, v)) = attrs.split_once('=') else {
                break;
            };
            let v = v.trim_start();
            let q = v
                .chars()
                .next()
                .ok_or(XmlError::Malformed("an attribute without a value"))?;
            let end = v[1..].find(q).ok_or_else(|| XmlError::UnclosedAttribute {
                attr: k.to_owned(),
                element: name.to_owned(),
            })?;
            el.attrs
                .insert(k.trim().to_owned(), unescape(&v[1..1 + end]));
            attrs = &v[end + 2..];
        }
        if empty {
            stack
                .last_mut()
                .ok_or(XmlError::Malformed("an element after the document"))?
                .children
                .push(el);
        } else {
            stack.push(el);
        }
    }
    match (stack.pop(), stack.is_empty()) {
        (Some(root), true) => root
            .children
            .into_iter()
            .find(|e| e.name == "mavlink")
            .ok_or(XmlError::Malformed("no <mavlink> element")),
        _ => Err(XmlError::Malformed("unclosed elements at the end")),
    }
}

/// A table cell: one line, pipes escaped.
fn cell(s: &str) -> String {
    s.split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
        .replace('|', "\\|")
}

/// The markdown reference of `xml` (a MAVLink definition file): every message with its fields
/// (type, units, enum, description; extension fields marked), and the entries of the
/// `MANIPULATOR_COMMAND` enum with the MAV_CMD each is sent as and its params.
pub fn dialect_markdown(xml: &str) -> Result<String, XmlError> {
    let root = parse(xml)?;
    let mut s = String::new();
    s.push_str("### Messages\n\n");
    for messages in root.all("messages") {
        for m in messages.all("message") {
            s.push_str(&format!(
                "#### {} ({})\n\n{}\n\n| field | type | units | enum | description |\n|---|---|---|---|---|\n",
                m.attr("name"),
                m.attr("id"),
                cell(&m.child_text("description"))
            ));
            let mut extension = false;
            for f in &m.children {
                match f.name.as_str() {
                    "extensions" => extension = true,
                    "field" => s.push_str(&format!(
                        "| `{}`{} | {} | {} | {} | {} |\n",
                        f.attr("name"),
                        if extension { " (ext)" } else { "" },
                        f.attr("type"),
                        f.attr("units"),
                        f.attr("enum"),
                        cell(&f.text)
                    )),
                    _ => {}
                }
            }
            s.push('\n');
        }
    }
    s.push_str(
        "### Commands (MANIPULATOR_COMMAND)\n\n| value | MANIPULATOR_COMMAND_... | sent as | \
         params and behaviour |\n|---|---|---|---|\n",
    );
    let commands = root
        .all("enums")
        .flat_map(|e| e.all("enum"))
        .find(|e| e.attr("name") == "MANIPULATOR_COMMAND")
        .ok_or(XmlError::Malformed("no MANIPULATOR_COMMAND enum"))?;
    for e in commands.all("entry") {
        let d = cell(&e.child_text("description"));
        // "Sent as MAV_CMD_X. The rest." -> ("MAV_CMD_X", "The rest.")
        let (sent_as, rest) = d
            .strip_prefix("Sent as ")
            .and_then(|r| r.split_once(". "))
            .map_or(("", d.as_str()), |(a, b)| (a, b));
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            e.attr("value"),
            e.attr("name")
                .strip_prefix("MANIPULATOR_COMMAND_")
                .unwrap_or(e.attr("name")),
            sent_as,
            rest
        ));
    }
    Ok(s)
}

/// `doc` with its dialect section replaced by the current reference; `None` if the markers
/// are missing.
pub fn with_reference(doc: &str, xml: &str) -> Result<Option<String>, XmlError> {
    if !(doc.contains(DOC_BEGIN) && doc.contains(DOC_END)) {
        return Ok(None);
    }
    let table = dialect_markdown(xml)?;
    Ok(between_markers(doc, DOC_BEGIN, DOC_END, &table))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_definition_renders_its_messages_and_commands() {
        let xml = r#"<?xml version="1.0"?>
<!-- a comment with <tags> -->
<mavlink>
  <enums>
    <enum name="MANIPULATOR_COMMAND">
      <entry value="31010" name="MANIPULATOR_COMMAND_SET_MODE">
        <description>Sent as MAV_CMD_USER_1. param1: mode (&gt; 0 | none).</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="61000" name="MANIPULATOR_STATUS">
      <description>State,
        streamed.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp.</field>
      <field type="uint8_t" name="state" enum="MANIPULATOR_STATE">State.</field>
      <extensions/>
      <field type="float" name="extra" units="m/s">Later.</field>
    </message>
  </messages>
</mavlink>"#;
        let md = dialect_markdown(xml).unwrap();
        assert!(
            md.contains("#### MANIPULATOR_STATUS (61000)\n\nState, streamed.\n"),
            "{md}"
        );
        assert!(
            md.contains("| `time_boot_ms` | uint32_t | ms |  | Timestamp. |"),
            "{md}"
        );
        assert!(
            md.contains("| `state` | uint8_t |  | MANIPULATOR_STATE | State. |"),
            "{md}"
        );
        assert!(
            md.contains("| `extra` (ext) | float | m/s |  | Later. |"),
            "{md}"
        );
        assert!(
            md.contains("| 31010 | SET_MODE | MAV_CMD_USER_1 | param1: mode (> 0 \\| none). |"),
            "{md}"
        );
        assert!(dialect_markdown("<mavlink><messages></mavlink>").is_err());
    }

    #[test]
    fn every_message_of_ours_is_in_the_reference() {
        use crate::link::dialect::MavMessage;
        use mavlink::Message;
        let md = dialect_markdown(MAVARM_XML).unwrap();
        for id in 61000..61100u32 {
            if let Some(m) = MavMessage::default_message_from_id(id) {
                assert!(
                    md.contains(&format!("#### {} ({id})", m.message_name())),
                    "{id} missing"
                );
            }
        }
        assert!(
            md.contains("| 31007 | CONTACT | MAV_CMD_SPATIAL_USER_3 |"),
            "{md}"
        );
    }

    #[test]
    fn the_doc_has_the_dialect_reference() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(DOC);
        let doc = std::fs::read_to_string(&path).unwrap();
        let want = with_reference(&doc, MAVARM_XML)
            .unwrap()
            .expect("docs/mavlink.md lacks the dialect markers");
        if want != doc {
            if std::env::var_os("MAVARM_BLESS").is_some() {
                std::fs::write(&path, want).unwrap();
            } else {
                panic!(
                    "docs/mavlink.md's message and command reference is stale: run \
                     `MAVARM_BLESS=1 cargo test -p mavarm --lib link::reference`"
                );
            }
        }
    }
}
