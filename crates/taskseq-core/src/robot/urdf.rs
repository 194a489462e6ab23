//! Reading URDF text into a checked robot description, apart from the kinematics built on it
//! (Pinocchio's parsers/algorithms split): one XML pass that checks what `urdf-rs` cannot and
//! makes real files acceptable to it ([`prepare_text`]), the uniqueness and reference checks of
//! links and joints, and the walk from a tip link up to a base link.

use std::collections::HashMap;

use crate::error::{Error, Result};

/// The 1-based line of byte `offset` of `text`.
fn line_at(text: &str, offset: u64) -> usize {
    let end = (offset as usize).min(text.len());
    1 + text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
}

/// An element being read: its name, `name` attribute and the line of its start tag.
struct Open {
    name: String,
    name_attr: Option<String>,
    line: usize,
}

/// The joint being read: name, type, start line, and whether a `<limit>` was seen.
struct JointSeen {
    name: String,
    kind: String,
    line: usize,
    has_limit: bool,
}

/// A start tag as the pass sees it: name, attributes (unescaped), byte range and line.
struct Tag {
    name: String,
    attrs: Vec<(String, String)>,
    start: usize,
    end: usize,
    line: usize,
    empty: bool,
}

impl Tag {
    fn attr(&self, key: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// The state of [`prepare_text`]'s one pass.
struct Pass<'s> {
    source: Option<&'s str>,
    open: Vec<Open>,
    joint: Option<JointSeen>,
    /// The last joint or link entered, for errors about unnamed elements.
    element: String,
    /// Depth of an open `<transmission>` or `<gazebo>` block (its content is not checked).
    skip_below: Option<usize>,
    /// Start offset and depth of an open `<texture>` without a filename (dropped through its end).
    texture_from: Option<(usize, usize)>,
    /// Byte ranges to replace, in file order.
    edits: Vec<(std::ops::Range<usize>, String)>,
}

/// One pass of quick-xml's reader (the XML parser urdf-rs itself reads with) over URDF text:
/// the checks `urdf-rs` cannot make once it has filled in defaults, and the edits that make
/// real-world files acceptable to it. Returns the text to hand to `urdf-rs`.
///
/// Checks, each error naming the element and its line: well-formed XML (every element closed,
/// end tags matching, attributes quoted and unique); no unexpanded xacro expression (`${...}`,
/// `$(...)`) in an attribute; a revolute or prismatic joint has a `<limit>` (the URDF
/// specification requires one; `continuous` is the unlimited revolute type). `<transmission>`
/// and `<gazebo>` blocks, whose `<joint>` elements are references, are not checked.
///
/// Edits: `<texture>` elements without a `filename` are dropped, and `<limit>` elements without
/// a `velocity` or `effort` get the value 0. Everything else, comments included, is copied
/// unchanged.
pub(crate) fn prepare_text(text: &str, source: Option<&str>) -> Result<String> {
    use quick_xml::events::Event;
    let mut reader = quick_xml::Reader::from_str(text);
    let mut pass = Pass {
        source,
        open: Vec::new(),
        joint: None,
        element: String::from("robot"),
        skip_below: None,
        texture_from: None,
        edits: Vec::new(),
    };
    loop {
        let start = reader.buffer_position() as usize;
        let event = reader
            .read_event()
            .map_err(|e| pass.malformed(line_at(text, reader.error_position()), e.to_string()))?;
        let end = reader.buffer_position() as usize;
        let (tag, empty) = match event {
            Event::Start(tag) => (tag, false),
            Event::Empty(tag) => (tag, true),
            Event::End(_) => {
                pass.end(end)?;
                continue;
            }
            Event::Eof => break,
            _ => continue,
        };
        let line = line_at(text, start as u64);
        let name = String::from_utf8_lossy(tag.name().as_ref()).into_owned();
        let mut attrs = Vec::new();
        for a in tag.attributes() {
            let a = a.map_err(|e| pass.malformed(line, format!("<{name}>: {e}")))?;
            let value = match a.unescape_value() {
                Ok(v) => v.into_owned(),
                Err(_) => String::from_utf8_lossy(&a.value).into_owned(),
            };
            attrs.push((String::from_utf8_lossy(a.key.as_ref()).into_owned(), value));
        }
        pass.start(Tag {
            name,
            attrs,
            start,
            end,
            line,
            empty,
        })?;
    }
    pass.finish(text)
}

impl Pass<'_> {
    fn malformed(&self, line: usize, what: String) -> Error {
        Error::urdf(self.source, format!("malformed URDF: line {line}: {what}"))
    }

    /// A start (or empty-element) tag: the edits it needs, then (outside skipped blocks) its checks.
    fn start(&mut self, tag: Tag) -> Result<()> {
        self.edit(&tag);
        if self.skip_below.is_none() {
            self.check_xacro(&tag)?;
            match tag.name.as_str() {
                "transmission" | "gazebo" if !tag.empty => self.skip_below = Some(self.open.len()),
                "joint" if !tag.empty => {
                    let n = tag.attr("name").unwrap_or("").to_owned();
                    self.element = format!("joint '{n}'");
                    self.joint = Some(JointSeen {
                        name: n,
                        kind: tag.attr("type").unwrap_or("").to_owned(),
                        line: tag.line,
                        has_limit: false,
                    });
                }
                "link" => self.element = format!("link '{}'", tag.attr("name").unwrap_or("")),
                _ => {}
            }
        }
        if !tag.empty {
            self.open.push(Open {
                name_attr: tag.attr("name").map(str::to_owned),
                name: tag.name,
                line: tag.line,
            });
        }
        Ok(())
    }

    /// The edits of a start tag: a `<texture>` without filename dropped, a `<limit>` completed.
    fn edit(&mut self, tag: &Tag) {
        match tag.name.as_str() {
            "texture" if tag.attr("filename").is_none() && self.texture_from.is_none() => {
                if tag.empty {
                    self.edits.push((tag.start..tag.end, String::new()));
                } else {
                    self.texture_from = Some((tag.start, self.open.len()));
                }
            }
            "limit" => {
                if let Some(j) = self.joint.as_mut() {
                    j.has_limit = true;
                }
                // Inserted right after the element's name, effort before velocity.
                let missing: String = ["effort", "velocity"]
                    .into_iter()
                    .filter(|k| tag.attr(k).is_none())
                    .map(|k| format!(" {k}=\"0\""))
                    .collect();
                if !missing.is_empty() {
                    let at = tag.start + 1 + tag.name.len();
                    self.edits.push((at..at, missing));
                }
            }
            _ => {}
        }
    }

    /// An attribute holding an unexpanded xacro expression is an error naming its element.
    fn check_xacro(&self, tag: &Tag) -> Result<()> {
        let Some((key, value)) = tag
            .attrs
            .iter()
            .find(|(_, v)| v.contains("${") || v.contains("$("))
        else {
            return Ok(());
        };
        let at = value.find("${").or_else(|| value.find("$(")).unwrap_or(0);
        let name = &tag.name;
        let owner = match (&self.joint, tag.attr("name")) {
            (_, Some(n)) => format!("<{name} name=\"{n}\">"),
            (Some(j), None) => format!("<{name}> of joint '{}'", j.name),
            (None, None) => format!("<{name}> in {}", self.element),
        };
        Err(Error::urdf(
            self.source,
            format!(
                "line {}: {owner}: attribute {key}=\"{}...\" holds an unexpanded xacro expression; run xacro first (xacro model.urdf.xacro > model.urdf)",
                tag.line,
                &value[at..]
            ),
        ))
    }

    /// An end tag ending at byte `end`: a skipped block or a dropped texture closes, and a
    /// closing revolute or prismatic joint must have had a `<limit>`.
    fn end(&mut self, end: usize) -> Result<()> {
        let closed = self.open.pop().expect("quick-xml matches end tags");
        if self.skip_below == Some(self.open.len()) {
            self.skip_below = None;
        }
        if let Some((from, depth)) = self.texture_from
            && depth == self.open.len()
        {
            // Nothing inside the dropped element is edited.
            self.edits.retain(|(r, _)| r.start < from);
            self.edits.push((from..end, String::new()));
            self.texture_from = None;
        }
        if closed.name == "joint"
            && self.skip_below.is_none()
            && let Some(j) = self.joint.take()
            && !j.has_limit
            && (j.kind == "revolute" || j.kind == "prismatic")
        {
            return Err(Error::urdf(
                self.source,
                format!(
                    "line {}: joint '{}' is {} but has no <limit lower=... upper=... effort=... velocity=...>; the URDF specification requires one (use type=\"continuous\" for an unlimited revolute joint)",
                    j.line, j.name, j.kind
                ),
            ));
        }
        Ok(())
    }

    /// An element left open is an error; otherwise `text` with the edits applied.
    fn finish(self, text: &str) -> Result<String> {
        if let Some(o) = self.open.last() {
            let named = o
                .name_attr
                .as_ref()
                .map(|n| format!(" name=\"{n}\""))
                .unwrap_or_default();
            return Err(self.malformed(o.line, format!("<{}{named}> is never closed", o.name)));
        }
        let mut out = String::with_capacity(text.len() + 16 * self.edits.len());
        let mut at = 0;
        for (range, with) in self.edits {
            out.push_str(&text[at..range.start]);
            out.push_str(&with);
            at = range.end;
        }
        out.push_str(&text[at..]);
        Ok(out)
    }
}

/// Link names in `names` closest to `wanted` (edit distance), for "did you mean" hints.
fn close_matches<'a>(wanted: &str, names: impl Iterator<Item = &'a str>) -> Vec<String> {
    fn dist(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut prev: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut cur = vec![i + 1; b.len() + 1];
            for (j, cb) in b.iter().enumerate() {
                cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                    .min(prev[j + 1] + 1)
                    .min(cur[j] + 1);
            }
            prev = cur;
        }
        prev[b.len()]
    }
    let mut scored: Vec<(usize, &str)> = names.map(|n| (dist(wanted, n), n)).collect();
    scored.sort();
    scored
        .into_iter()
        .take(3)
        .filter(|(d, _)| *d <= wanted.len().max(3))
        .map(|(_, n)| n.to_owned())
        .collect()
}

/// Parses URDF text (after [`prepare_text`]) and checks that link and joint names are unique,
/// that every joint's links exist and that no link has two parent joints. `source` names the file
/// in errors. Returns the robot and, per child link, the index of its parent joint.
pub(crate) fn read_robot(
    text: &str,
    source: Option<&str>,
) -> Result<(urdf_rs::Robot, HashMap<String, usize>)> {
    let robot = urdf_rs::read_from_string(&prepare_text(text, source)?)
        .map_err(|e| Error::urdf(source, format!("malformed URDF: {e}")))?;
    for j in &robot.joints {
        check_joint_numbers(j, source)?;
    }
    let mut link_names = HashMap::new();
    for l in &robot.links {
        if link_names.insert(l.name.as_str(), ()).is_some() {
            return Err(Error::urdf(
                source,
                format!("link name '{}' appears twice", l.name),
            ));
        }
    }
    let mut joint_names = HashMap::new();
    let mut parent_joint: HashMap<&str, usize> = HashMap::new();
    for (i, j) in robot.joints.iter().enumerate() {
        if joint_names.insert(j.name.as_str(), ()).is_some() {
            return Err(Error::urdf(
                source,
                format!("joint name '{}' appears twice", j.name),
            ));
        }
        for (role, link) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !link_names.contains_key(link.as_str()) {
                return Err(Error::urdf(
                    source,
                    format!("joint '{}': {role} link '{link}' is not defined", j.name),
                ));
            }
        }
        if let Some(other) = parent_joint.insert(j.child.link.as_str(), i) {
            return Err(Error::urdf(
                source,
                format!(
                    "link '{}' is the child of two joints ('{}' and '{}')",
                    j.child.link, robot.joints[other].name, j.name
                ),
            ));
        }
    }
    let parent_joint = parent_joint
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v))
        .collect();
    Ok((robot, parent_joint))
}

/// Every number of a joint is finite (`<origin>`, `<axis>`, `<limit>` bounds) and `lower <=
/// upper` for the limited types; errors name the joint and the attribute.
fn check_joint_numbers(j: &urdf_rs::Joint, source: Option<&str>) -> Result<()> {
    let bad = |what: &str, v: &[f64]| {
        Error::urdf(
            source,
            format!("joint '{}': {what} {v:?} is not finite", j.name),
        )
    };
    if j.origin.xyz.iter().any(|v| !v.is_finite()) {
        return Err(bad("<origin xyz>", &j.origin.xyz[..]));
    }
    if j.origin.rpy.iter().any(|v| !v.is_finite()) {
        return Err(bad("<origin rpy>", &j.origin.rpy[..]));
    }
    if j.axis.xyz.iter().any(|v| !v.is_finite()) {
        return Err(bad("<axis xyz>", &j.axis.xyz[..]));
    }
    if matches!(
        j.joint_type,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
    ) {
        let (lo, hi) = (j.limit.lower, j.limit.upper);
        if !lo.is_finite() || !hi.is_finite() {
            return Err(bad("<limit lower upper>", &[lo, hi]));
        }
        if lo > hi {
            return Err(Error::urdf(
                source,
                format!(
                    "joint '{}': <limit lower=\"{lo}\" upper=\"{hi}\"> has lower > upper",
                    j.name
                ),
            ));
        }
    }
    Ok(())
}

/// The joints (indices into `robot.joints`) on the path from `base` down to `tip`, in order;
/// an error names an unknown link (with close matches) or a base that is not an ancestor of the tip.
pub(crate) fn path_down(
    robot: &urdf_rs::Robot,
    parent_joint: &HashMap<String, usize>,
    base: &str,
    tip: &str,
    source: Option<&str>,
) -> Result<Vec<usize>> {
    let link_names: HashMap<&str, ()> = robot.links.iter().map(|l| (l.name.as_str(), ())).collect();
    for (role, name) in [("base", base), ("tip", tip)] {
        if !link_names.contains_key(name) {
            let hint = close_matches(name, robot.links.iter().map(|l| l.name.as_str()));
            return Err(Error::urdf(
                source,
                format!(
                    "unknown {role} link '{name}'{}",
                    if hint.is_empty() {
                        String::new()
                    } else {
                        format!("; did you mean {}?", hint.join(", "))
                    }
                ),
            ));
        }
    }
    // Walk up from the tip to the base.
    let mut path_rev = Vec::new();
    let mut link = tip;
    let mut steps = 0;
    while link != base {
        let Some(&ji) = parent_joint.get(link) else {
            return Err(Error::urdf(
                source,
                format!(
                    "no path from base '{base}' down to tip '{tip}': '{base}' is not an ancestor of '{tip}' in the URDF tree (walking up from the tip reached the root '{link}')"
                ),
            ));
        };
        path_rev.push(ji);
        link = robot.joints[ji].parent.link.as_str();
        steps += 1;
        if steps > robot.joints.len() {
            return Err(Error::urdf(source, "the joint graph has a cycle"));
        }
    }
    path_rev.reverse();
    let path = path_rev;

    Ok(path)
}

/// The one link that is no joint's child; a URDF with several (a forest) is an error naming them.
pub(crate) fn root_link<'r>(
    robot: &'r urdf_rs::Robot,
    parent_joint: &HashMap<String, usize>,
    source: Option<&str>,
) -> Result<&'r str> {
    let roots: Vec<&str> = robot
        .links
        .iter()
        .map(|l| l.name.as_str())
        .filter(|l| !parent_joint.contains_key(*l))
        .collect();
    match roots[..] {
        [root] => Ok(root),
        _ => Err(Error::urdf(
            source,
            format!(
                "the URDF has {} root links ({}); a robot is one tree with one root",
                roots.len(),
                roots.join(", ")
            ),
        )),
    }
}

/// One joint of a [`UrdfSummary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointSummary {
    /// Joint name.
    pub name: String,
    /// `revolute`, `continuous`, `prismatic`, `fixed`, `floating` or `planar`.
    pub kind: String,
    /// Parent link.
    pub parent: String,
    /// Child link.
    pub child: String,
    /// Lower limit (revolute and prismatic joints; -inf for continuous ones).
    pub lower: Option<f64>,
    /// Upper limit (revolute and prismatic joints; +inf for continuous ones).
    pub upper: Option<f64>,
}

/// What a URDF holds, checked as the planner checks it: its links, its joints with types and
/// limits, its root and the chains from the root to each leaf link (`taskseq inspect model.urdf`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UrdfSummary {
    /// `<robot name>`.
    pub name: String,
    /// The root link.
    pub root: String,
    /// Link names, file order.
    pub links: Vec<String>,
    /// Joints, file order.
    pub joints: Vec<JointSummary>,
    /// For each leaf link (a link with no child), the links from the root down to it.
    pub chains: Vec<Vec<String>>,
    /// Movable (revolute, continuous, prismatic) joints on each chain, same order.
    pub chain_dofs: Vec<usize>,
}

impl UrdfSummary {
    /// Reads and checks URDF text (`source` names the file in errors).
    pub fn parse(text: &str, source: Option<&str>) -> Result<UrdfSummary> {
        let (robot, parent_joint) = read_robot(text, source)?;
        let root = root_link(&robot, &parent_joint, source)?;
        let joints: Vec<JointSummary> = robot
            .joints
            .iter()
            .map(|j| {
                use urdf_rs::JointType as T;
                let (lower, upper) = match j.joint_type {
                    T::Revolute | T::Prismatic => (Some(j.limit.lower), Some(j.limit.upper)),
                    T::Continuous => (Some(f64::NEG_INFINITY), Some(f64::INFINITY)),
                    _ => (None, None),
                };
                JointSummary {
                    name: j.name.clone(),
                    kind: format!("{:?}", j.joint_type).to_lowercase(),
                    parent: j.parent.link.clone(),
                    child: j.child.link.clone(),
                    lower,
                    upper,
                }
            })
            .collect();
        let has_child: std::collections::HashSet<&str> = robot
            .joints
            .iter()
            .map(|j| j.parent.link.as_str())
            .collect();
        let mut chains = Vec::new();
        let mut chain_dofs = Vec::new();
        for leaf in robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|l| !has_child.contains(l))
        {
            let mut links = vec![leaf.to_owned()];
            let mut dofs = 0;
            let mut link = leaf;
            while let Some(&ji) = parent_joint.get(link) {
                let j = &robot.joints[ji];
                dofs += usize::from(matches!(
                    j.joint_type,
                    urdf_rs::JointType::Revolute
                        | urdf_rs::JointType::Continuous
                        | urdf_rs::JointType::Prismatic
                ));
                link = j.parent.link.as_str();
                links.push(link.to_owned());
            }
            links.reverse();
            chains.push(links);
            chain_dofs.push(dofs);
        }
        Ok(UrdfSummary {
            name: robot.name.clone(),
            root: root.to_owned(),
            links: robot.links.iter().map(|l| l.name.clone()).collect(),
            joints,
            chains,
            chain_dofs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        prepare_text(text, Some("r.urdf")).unwrap_err().to_string()
    }

    #[test]
    fn malformed_xml_names_the_line() {
        let e = err("<robot name=\"r\">\n  <link name=\"a\">\n</robot>");
        assert!(
            e.contains("r.urdf") && e.contains("malformed URDF: line 3"),
            "{e}"
        );
        let e = err("<robot name=\"r\">\n  <link name=\"a\"/>\n  <link name=\"b\">\n");
        assert!(
            e.contains("line 3: <link name=\"b\"> is never closed"),
            "{e}"
        );
        let e = err("<robot>\n<joint name=\"a\" name=\"b\"/></robot>");
        assert!(e.contains("line 2: <joint>"), "{e}");
    }

    #[test]
    fn unexpanded_xacro_and_missing_limit_name_the_element_and_line() {
        let e = err(
            "<robot name=\"r\">\n<joint name=\"j\" type=\"fixed\">\n<origin xyz=\"${a} 0 0\"/></joint></robot>",
        );
        assert!(
            e.contains("line 3: <origin> of joint 'j': attribute xyz=\"${a} 0 0...\""),
            "{e}"
        );
        let e = err(
            "<robot>\n\n<joint name=\"e\" type=\"prismatic\"><axis xyz=\"1 0 0\"/></joint></robot>",
        );
        assert!(
            e.contains("line 3: joint 'e' is prismatic but has no <limit"),
            "{e}"
        );
        // A <limit> makes the joint complete; <transmission> and <gazebo> hold only references.
        let ok = "<robot><joint name=\"e\" type=\"revolute\"><limit lower=\"0\" upper=\"1\"/></joint>\
                  <transmission><joint name=\"e\" type=\"revolute\"></joint></transmission>\
                  <gazebo><plugin filename=\"$(find x)\"/></gazebo></robot>";
        assert!(prepare_text(ok, None).is_ok());
    }

    #[test]
    fn edits_drop_empty_textures_and_complete_limits_and_copy_the_rest() {
        let text = "<robot><!-- <texture/> --><material name=\"m\"><texture><limit/></texture>\
                    <texture filename=\"t.png\"/><texture/></material>\
                    <limit velocity=\"2\" lower=\"-1\"/><limit effort=\"1\"/></robot>";
        assert_eq!(
            prepare_text(text, None).unwrap(),
            "<robot><!-- <texture/> --><material name=\"m\">\
             <texture filename=\"t.png\"/></material>\
             <limit effort=\"0\" velocity=\"2\" lower=\"-1\"/><limit velocity=\"0\" effort=\"1\"/></robot>"
        );
    }
}
