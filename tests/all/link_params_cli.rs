//! `mavarm params`: the parameter table, as text and as the README's Markdown.

use crate::common::mavarm;

#[test]
fn params_prints_every_parameter_with_its_range() {
    let (code, out, err) = mavarm(&["params"]);
    assert_eq!(code, 0, "{err}");
    for p in mavarm::link::PARAMS {
        let line = out
            .lines()
            .find(|l| l.split_whitespace().next() == Some(p.id))
            .unwrap_or_else(|| panic!("{} missing: {out}", p.id));
        assert!(line.contains(p.description), "{line}");
    }
    let (code, md, _) = mavarm(&["params", "--markdown"]);
    assert_eq!(code, 0);
    assert_eq!(
        md.trim_end(),
        mavarm::link::params::table_markdown().trim_end()
    );
}
