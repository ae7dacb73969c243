//! A RON syntax tree that keeps every name, and dotted paths into it.
//!
//! `ron::Value` drops struct and enum-variant names (`Euler(dt: 0.005)`
//! becomes a bare map), and a scenario's plugins are written `name(…)`, so a
//! sweep cannot edit a scenario through `ron::Value` without losing what the
//! file says. Nor can it edit the typed settings and their resolved RON: a
//! resolved plugin carries values derived from other settings (a droplet's
//! radius from the aspect ratios), which would go stale when an aspect ratio
//! is varied. So a sweep edits the scenario *as written*, on this small tree,
//! and checks each path against the tree of the fully resolved scenario,
//! which has every field and its type; the edited text is then parsed and
//! validated by [`crate::scenario::Scenario::parse`] like any scenario file.
//!
//! Path syntax (segments separated by `.`):
//! - a struct field by name: `stop.cells`, `physics.division_time`;
//! - a list entry by index (`populations.1`) or by name: the entry whose
//!   `name` field is that string (`populations.B`) or whose struct or
//!   variant name it is (`plugins.droplet`);
//! - a map entry by key: `plugins.0.droplet.counts.A`;
//! - an enum variant's or plugin's name may be written as a segment of its
//!   own and must then match (`plugins.0.droplet.radius`, `stepper.Euler.dt`);
//!   it may also be left out (`stepper.dt`);
//! - `Some(…)` is looked through.
//!
//! A field the file leaves out (its default applies) may be set: it is
//! added, with the resolved default as the starting point of any deeper path.

use std::fmt::Write as _;

/// A RON value with its names kept.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    /// A literal or a bare identifier, as written: `2.5`, `"A"`, `'c'`,
    /// `true`, `None`, `EqualDivisionTime`.
    Atom(String),
    /// `name(…)` or `(…)`: a struct, tuple, enum variant or plugin.
    Tuple {
        /// The struct, variant or plugin name, if written.
        name: Option<String>,
        /// Its contents.
        body: Body,
    },
    /// `[a, b, …]`.
    List(Vec<Node>),
    /// `{k: v, …}`.
    Map(Vec<(Node, Node)>),
}

/// The contents of a `(…)`.
#[derive(Clone, Debug, PartialEq)]
pub enum Body {
    /// `(a: 1, b: 2)`, and the empty `()`.
    Fields(Vec<(String, Node)>),
    /// `(1, 2)`, e.g. `Some(5)` or a coordinate pair.
    Items(Vec<Node>),
}

/// What kind of value a node holds, for type checks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// An integer literal.
    Int,
    /// A real number literal.
    Float,
    /// A string.
    Str,
    /// A character.
    Char,
    /// `true` or `false`.
    Bool,
    /// `None`.
    None,
    /// A bare identifier (a unit enum variant).
    Ident,
    /// `(…)` or `name(…)`.
    Tuple,
    /// A list.
    List,
    /// A map.
    Map,
}

impl Kind {
    fn describe(self) -> &'static str {
        match self {
            Kind::Int => "an integer",
            Kind::Float => "a number",
            Kind::Str => "a string",
            Kind::Char => "a character",
            Kind::Bool => "true or false",
            Kind::None => "None",
            Kind::Ident => "a name",
            Kind::Tuple => "a `(…)` value",
            Kind::List => "a list `[…]`",
            Kind::Map => "a map `{…}`",
        }
    }
}

impl Node {
    /// The kind of this node.
    pub fn kind(&self) -> Kind {
        match self {
            Node::Atom(a) => atom_kind(a),
            Node::Tuple { .. } => Kind::Tuple,
            Node::List(_) => Kind::List,
            Node::Map(_) => Kind::Map,
        }
    }

    /// The number this node holds, if it is a number literal.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Node::Atom(a) if matches!(atom_kind(a), Kind::Int | Kind::Float) => {
                a.replace('_', "").parse().ok()
            }
            _ => None,
        }
    }

    /// The text of a string literal (escapes not decoded), or of a bare identifier.
    fn key_text(&self) -> Option<&str> {
        match self {
            Node::Atom(a) if a.len() >= 2 && a.starts_with('"') && a.ends_with('"') => {
                Some(&a[1..a.len() - 1])
            }
            Node::Atom(a) if atom_kind(a) == Kind::Ident => Some(a),
            _ => None,
        }
    }

    /// A struct field of this node.
    fn field(&self, name: &str) -> Option<&Node> {
        match self {
            Node::Tuple {
                body: Body::Fields(f),
                ..
            } => f.iter().find(|(k, _)| k == name).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Compact RON text of this node.
    pub fn to_ron(&self) -> String {
        let mut s = String::new();
        self.write(&mut s);
        s
    }

    fn write(&self, out: &mut String) {
        match self {
            Node::Atom(a) => out.push_str(a),
            Node::Tuple { name, body } => {
                if let Some(n) = name {
                    out.push_str(n);
                }
                out.push('(');
                match body {
                    Body::Fields(fields) => {
                        for (i, (k, v)) in fields.iter().enumerate() {
                            if i > 0 {
                                out.push_str(", ");
                            }
                            let _ = write!(out, "{k}: ");
                            v.write(out);
                        }
                    }
                    Body::Items(items) => {
                        for (i, v) in items.iter().enumerate() {
                            if i > 0 {
                                out.push_str(", ");
                            }
                            v.write(out);
                        }
                    }
                }
                out.push(')');
            }
            Node::List(items) => {
                out.push('[');
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    v.write(out);
                }
                out.push(']');
            }
            Node::Map(entries) => {
                out.push('{');
                for (i, (k, v)) in entries.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    k.write(out);
                    out.push_str(": ");
                    v.write(out);
                }
                out.push('}');
            }
        }
    }

    /// RON text of a whole document: top-level struct fields one per line.
    pub fn to_ron_document(&self) -> String {
        match self {
            Node::Tuple {
                name: None,
                body: Body::Fields(fields),
            } => {
                let mut s = String::from("(\n");
                for (k, v) in fields {
                    let _ = writeln!(s, "    {k}: {},", v.to_ron());
                }
                s.push_str(")\n");
                s
            }
            other => other.to_ron() + "\n",
        }
    }
}

fn atom_kind(a: &str) -> Kind {
    let first = a.chars().next().unwrap_or(' ');
    if first == '"' || a.starts_with("r#") || a.starts_with("r\"") {
        Kind::Str
    } else if first == '\'' {
        Kind::Char
    } else if a == "true" || a == "false" {
        Kind::Bool
    } else if a == "None" {
        Kind::None
    } else if first.is_ascii_digit() || first == '-' || first == '+' || first == '.' {
        let body = a.trim_start_matches(['-', '+']);
        let hex = body.starts_with("0x") || body.starts_with("0b") || body.starts_with("0o");
        if !hex && (body.contains(['.', 'e', 'E']) || body == "inf" || body == "NaN") {
            Kind::Float
        } else {
            Kind::Int
        }
    } else if a == "inf" || a == "NaN" {
        Kind::Float
    } else {
        Kind::Ident
    }
}

/// A parse error with its byte offset.
#[derive(Debug)]
pub struct ParseError {
    /// Byte offset into the text.
    pub offset: usize,
    /// What went wrong.
    pub message: String,
}

/// Parse a RON document: optional `#![enable(…)]` attributes (returned as
/// written), then one value.
pub fn parse_document(text: &str) -> Result<(Vec<String>, Node), ParseError> {
    let mut p = Parser { s: text, i: 0 };
    let mut attributes = Vec::new();
    p.skip_ws()?;
    while p.rest().starts_with("#!") {
        let start = p.i;
        let end = p
            .rest()
            .find(']')
            .ok_or_else(|| p.error("unclosed attribute"))?;
        p.i += end + 1;
        attributes.push(text[start..p.i].to_string());
        p.skip_ws()?;
    }
    let node = p.value()?;
    p.skip_ws()?;
    if p.i < text.len() {
        return Err(p.error("text after the value"));
    }
    Ok((attributes, node))
}

/// Parse a single RON value.
pub fn parse_value(text: &str) -> Result<Node, ParseError> {
    let mut p = Parser { s: text, i: 0 };
    p.skip_ws()?;
    let node = p.value()?;
    p.skip_ws()?;
    if p.i < text.len() {
        return Err(p.error("text after the value"));
    }
    Ok(node)
}

struct Parser<'a> {
    s: &'a str,
    i: usize,
}

impl<'a> Parser<'a> {
    fn rest(&self) -> &'a str {
        &self.s[self.i..]
    }

    fn peek(&self) -> Option<char> {
        self.rest().chars().next()
    }

    fn error(&self, message: &str) -> ParseError {
        ParseError {
            offset: self.i,
            message: message.to_string(),
        }
    }

    fn skip_ws(&mut self) -> Result<(), ParseError> {
        loop {
            let r = self.rest();
            let trimmed = r.trim_start();
            self.i += r.len() - trimmed.len();
            if trimmed.starts_with("//") {
                self.i += trimmed.find('\n').unwrap_or(trimmed.len());
            } else if trimmed.starts_with("/*") {
                // Block comments nest in RON.
                let mut depth = 0usize;
                let bytes = self.s.as_bytes();
                loop {
                    if self.i + 1 >= bytes.len() {
                        return Err(self.error("unclosed block comment"));
                    }
                    if &bytes[self.i..self.i + 2] == b"/*" {
                        depth += 1;
                        self.i += 2;
                    } else if &bytes[self.i..self.i + 2] == b"*/" {
                        depth -= 1;
                        self.i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        self.i += 1;
                    }
                }
            } else {
                return Ok(());
            }
        }
    }

    fn expect(&mut self, c: char) -> Result<(), ParseError> {
        self.skip_ws()?;
        if self.peek() == Some(c) {
            self.i += c.len_utf8();
            Ok(())
        } else {
            Err(self.error(&format!("expected `{c}`")))
        }
    }

    fn ident(&mut self) -> Option<String> {
        let r = self.rest();
        let raw = r.starts_with("r#") && !r.starts_with("r#\"");
        let start = if raw { 2 } else { 0 };
        let len = r[start..]
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(r.len() - start);
        let first = r[start..].chars().next()?;
        if len == 0 || !(first.is_ascii_alphabetic() || first == '_') {
            return None;
        }
        let name = r[..start + len].to_string();
        self.i += start + len;
        Some(name)
    }

    /// Separator handling shared by lists, maps and tuples: after an entry,
    /// either `,` or the closing bracket.
    fn after_entry(&mut self, close: char) -> Result<bool, ParseError> {
        self.skip_ws()?;
        match self.peek() {
            Some(',') => {
                self.i += 1;
                self.skip_ws()?;
                if self.peek() == Some(close) {
                    self.i += 1;
                    return Ok(true);
                }
                Ok(false)
            }
            Some(c) if c == close => {
                self.i += 1;
                Ok(true)
            }
            _ => Err(self.error(&format!("expected `,` or `{close}`"))),
        }
    }

    fn value(&mut self) -> Result<Node, ParseError> {
        self.skip_ws()?;
        let start = self.i;
        match self.peek() {
            None => Err(self.error("expected a value")),
            Some('[') => {
                self.i += 1;
                self.skip_ws()?;
                let mut items = Vec::new();
                if self.peek() == Some(']') {
                    self.i += 1;
                    return Ok(Node::List(items));
                }
                loop {
                    items.push(self.value()?);
                    if self.after_entry(']')? {
                        return Ok(Node::List(items));
                    }
                }
            }
            Some('{') => {
                self.i += 1;
                self.skip_ws()?;
                let mut entries = Vec::new();
                if self.peek() == Some('}') {
                    self.i += 1;
                    return Ok(Node::Map(entries));
                }
                loop {
                    let k = self.value()?;
                    self.expect(':')?;
                    let v = self.value()?;
                    entries.push((k, v));
                    if self.after_entry('}')? {
                        return Ok(Node::Map(entries));
                    }
                }
            }
            Some('(') => self.tuple(None),
            Some('"') => {
                self.i += 1;
                loop {
                    match self.peek() {
                        None => return Err(self.error("unclosed string")),
                        Some('\\') => self.i += 2,
                        Some('"') => {
                            self.i += 1;
                            break;
                        }
                        Some(c) => self.i += c.len_utf8(),
                    }
                }
                Ok(Node::Atom(self.s[start..self.i].to_string()))
            }
            Some('\'') => {
                self.i += 1;
                if self.peek() == Some('\\') {
                    self.i += 1;
                }
                let c = self
                    .peek()
                    .ok_or_else(|| self.error("unclosed character"))?;
                self.i += c.len_utf8();
                self.expect('\'')?;
                Ok(Node::Atom(self.s[start..self.i].to_string()))
            }
            Some('r') if self.rest().starts_with("r\"") || self.rest().starts_with("r#\"") => {
                let hashes = self.rest()[1..].chars().take_while(|&c| c == '#').count();
                let close = format!("\"{}", "#".repeat(hashes));
                self.i += 2 + hashes;
                let end = self
                    .rest()
                    .find(&close)
                    .ok_or_else(|| self.error("unclosed raw string"))?;
                self.i += end + close.len();
                Ok(Node::Atom(self.s[start..self.i].to_string()))
            }
            Some(c) if c.is_ascii_digit() || c == '-' || c == '+' || c == '.' => {
                self.i += 1;
                let mut prev = c;
                while let Some(c) = self.peek() {
                    let exp_sign = (c == '-' || c == '+') && (prev == 'e' || prev == 'E');
                    if c.is_ascii_alphanumeric() || c == '_' || c == '.' || exp_sign {
                        self.i += 1;
                        prev = c;
                    } else {
                        break;
                    }
                }
                Ok(Node::Atom(self.s[start..self.i].to_string()))
            }
            Some(_) => {
                let name = self.ident().ok_or_else(|| self.error("expected a value"))?;
                let save = self.i;
                self.skip_ws()?;
                if self.peek() == Some('(') {
                    self.tuple(Some(name))
                } else {
                    self.i = save;
                    Ok(Node::Atom(name))
                }
            }
        }
    }

    fn tuple(&mut self, name: Option<String>) -> Result<Node, ParseError> {
        self.expect('(')?;
        self.skip_ws()?;
        if self.peek() == Some(')') {
            self.i += 1;
            return Ok(Node::Tuple {
                name,
                body: Body::Fields(Vec::new()),
            });
        }
        // Named fields when the first entry is `ident :`.
        let save = self.i;
        let named = match self.ident() {
            Some(_) => {
                self.skip_ws()?;
                self.peek() == Some(':')
            }
            None => false,
        };
        self.i = save;
        if named {
            let mut fields = Vec::new();
            loop {
                self.skip_ws()?;
                let k = self
                    .ident()
                    .ok_or_else(|| self.error("expected a field name"))?;
                self.expect(':')?;
                let v = self.value()?;
                fields.push((k, v));
                if self.after_entry(')')? {
                    return Ok(Node::Tuple {
                        name,
                        body: Body::Fields(fields),
                    });
                }
            }
        } else {
            let mut items = Vec::new();
            loop {
                items.push(self.value()?);
                if self.after_entry(')')? {
                    return Ok(Node::Tuple {
                        name,
                        body: Body::Items(items),
                    });
                }
            }
        }
    }
}

/// Whether `value` may replace `schema` (a node of the resolved scenario).
fn compatible(schema: &Node, value: &Node) -> bool {
    use Kind::*;
    let (s, v) = (schema.kind(), value.kind());
    if v == None || s == None {
        // An optional setting: `None` or any value (checked when parsed).
        return true;
    }
    if let Node::Tuple {
        name: Some(n),
        body: Body::Items(items),
    } = schema
        && n == "Some"
        && items.len() == 1
    {
        return compatible(&items[0], value);
    }
    match s {
        Float => matches!(v, Int | Float),
        // A unit variant may be replaced by another variant, with or without fields.
        Ident => matches!(v, Ident | Tuple),
        Tuple if matches!(schema, Node::Tuple { name: Some(_), .. }) => matches!(v, Ident | Tuple),
        other => other == v,
    }
}

fn list_index(
    items: &[Node],
    seg: &str,
    at: &str,
    list: impl Fn(usize) -> Option<String>,
) -> Result<usize, String> {
    if let Ok(i) = seg.parse::<usize>() {
        if i < items.len() {
            return Ok(i);
        }
        return Err(format!(
            "`{at}` has {} entries (0 to {}), not {i}",
            items.len(),
            items.len().saturating_sub(1)
        ));
    }
    let matches: Vec<usize> = items
        .iter()
        .enumerate()
        .filter(|(_, n)| {
            matches!(n, Node::Tuple { name: Some(nm), .. } if nm == seg)
                || n.field("name").and_then(Node::key_text) == Some(seg)
        })
        .map(|(i, _)| i)
        .collect();
    match matches.as_slice() {
        [i] => Ok(*i),
        [] => {
            let names: Vec<String> = (0..items.len()).filter_map(list).collect();
            Err(format!(
                "`{at}` has no entry `{seg}` (give an index 0 to {}{})",
                items.len().saturating_sub(1),
                if names.is_empty() {
                    String::new()
                } else {
                    format!(" or a name: {}", names.join(", "))
                }
            ))
        }
        _ => Err(format!(
            "`{at}` has {} entries named `{seg}`: give an index",
            matches.len()
        )),
    }
}

fn entry_name(n: &Node) -> Option<String> {
    match n {
        Node::Tuple { name: Some(nm), .. } => Some(nm.clone()),
        _ => n.field("name").and_then(Node::key_text).map(str::to_string),
    }
}

fn join(at: &str, seg: &str) -> String {
    if at.is_empty() {
        seg.to_string()
    } else {
        format!("{at}.{seg}")
    }
}

/// Set the value at `path` in `node` (the scenario as written) to `value`,
/// checking the path and the value's type against `schema` (the resolved
/// scenario, which has every field). Errors name the path.
pub fn set_path(node: &mut Node, schema: &Node, path: &str, value: Node) -> Result<(), String> {
    if path.is_empty() {
        return Err("the path is empty".into());
    }
    let segs: Vec<&str> = path.split('.').collect();
    if segs.iter().any(|s| s.is_empty()) {
        return Err(format!("`{path}` has an empty segment"));
    }
    set_at(node, schema, &segs, "", value)
}

fn set_at(
    node: &mut Node,
    schema: &Node,
    segs: &[&str],
    at: &str,
    value: Node,
) -> Result<(), String> {
    let Some((&seg, rest)) = segs.split_first() else {
        if !compatible(schema, &value) {
            return Err(format!(
                "`{at}` is {} (here {}), not {} like {}",
                schema.kind().describe(),
                schema.to_ron(),
                value.kind().describe(),
                value.to_ron()
            ));
        }
        *node = value;
        return Ok(());
    };
    // `Some(x)` is transparent.
    if let (
        Node::Tuple {
            name: Some(n),
            body: Body::Items(items),
        },
        Node::Tuple {
            name: Some(sn),
            body: Body::Items(sitems),
        },
    ) = (&mut *node, schema)
        && n == "Some"
        && sn == "Some"
        && items.len() == 1
        && sitems.len() == 1
        && seg != "Some"
    {
        return set_at(&mut items[0], &sitems[0], segs, at, value);
    }
    // A variant's or plugin's name, written as its own segment.
    if let Node::Tuple { name: Some(n), .. } = &*node
        && n == seg
    {
        return set_at(node, schema, rest, &join(at, seg), value);
    }
    let here = if at.is_empty() {
        "the scenario".to_string()
    } else {
        format!("`{at}`")
    };
    match node {
        Node::Tuple {
            name,
            body: Body::Fields(fields),
        } => {
            let Node::Tuple {
                body: Body::Fields(sfields),
                ..
            } = schema
            else {
                return Err(format!("{here} has no field `{seg}`"));
            };
            let Some((_, schild)) = sfields.iter().find(|(k, _)| k == seg) else {
                let known: Vec<&str> = sfields.iter().map(|(k, _)| k.as_str()).collect();
                let variant = name
                    .as_deref()
                    .map_or(String::new(), |n| format!(" (it is `{n}(…)`)"));
                return Err(format!(
                    "{here}{variant} has no field `{seg}`; its fields: {}",
                    known.join(", ")
                ));
            };
            let i = match fields.iter().position(|(k, _)| k == seg) {
                Some(i) => i,
                None => {
                    // Not written in the file: start from the resolved default.
                    fields.push((seg.to_string(), schild.clone()));
                    fields.len() - 1
                }
            };
            set_at(&mut fields[i].1, schild, rest, &join(at, seg), value)
        }
        Node::Tuple {
            body: Body::Items(items),
            ..
        } => {
            let Node::Tuple {
                body: Body::Items(sitems),
                ..
            } = schema
            else {
                return Err(format!("{here} has no entry `{seg}`"));
            };
            let i = list_index(items, seg, at, |_| None)?;
            let schild = sitems
                .get(i)
                .ok_or_else(|| format!("{here} has no entry {i}"))?;
            set_at(&mut items[i], schild, rest, &join(at, seg), value)
        }
        Node::List(items) => {
            let Node::List(sitems) = schema else {
                return Err(format!("{here} is not a list"));
            };
            let i = list_index(items, seg, at, |k| items.get(k).and_then(entry_name))?;
            let schild = sitems
                .get(i)
                .ok_or_else(|| format!("{here} has no entry {i} in the resolved scenario"))?;
            set_at(&mut items[i], schild, rest, &join(at, seg), value)
        }
        Node::Map(entries) => {
            let Node::Map(sentries) = schema else {
                return Err(format!("{here} is not a map"));
            };
            let schild = sentries
                .iter()
                .find(|(k, _)| k.key_text() == Some(seg))
                .map(|(_, v)| v);
            let i = match entries.iter().position(|(k, _)| k.key_text() == Some(seg)) {
                Some(i) => i,
                None => {
                    let Some(schild) = schild else {
                        let known: Vec<String> = sentries
                            .iter()
                            .filter_map(|(k, _)| k.key_text().map(str::to_string))
                            .collect();
                        return Err(format!(
                            "{here} has no key `{seg}`; its keys: {}",
                            known.join(", ")
                        ));
                    };
                    entries.push((Node::Atom(format!("\"{seg}\"")), schild.clone()));
                    entries.len() - 1
                }
            };
            // A key the file lists but the resolved scenario lacks keeps the
            // file's value as its own schema.
            let schild = schild.cloned().unwrap_or_else(|| entries[i].1.clone());
            set_at(&mut entries[i].1, &schild, rest, &join(at, seg), value)
        }
        Node::Atom(a) => Err(format!(
            "{here} is `{a}`, which has no part `{seg}`; set `{at}` as a whole"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(text: &str) -> Node {
        parse_document(text).unwrap().1
    }

    #[test]
    fn round_trip_keeps_names() {
        let text = r#"#![enable(implicit_some)]
        // comment
        (
            seed: 7, /* block /* nested */ */
            stepper: Euler(dt: 0.005),
            populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 1e1)],
            stop: (cells: 25_000, time: None),
            plugins: [droplet(counts: {"A": 25, "B": 25}, centre: (0.0, -1.5)), tracer_ring()],
        )"#;
        let (attrs, n) = parse_document(text).unwrap();
        assert_eq!(attrs, vec!["#![enable(implicit_some)]".to_string()]);
        let again = doc(&n.to_ron());
        assert_eq!(n, again);
        assert!(
            n.to_ron()
                .contains("droplet(counts: {\"A\": 25, \"B\": 25}")
        );
        assert!(n.to_ron().contains("stepper: Euler(dt: 0.005)"));
        assert_eq!(atom_kind("1e1"), Kind::Float);
        assert_eq!(atom_kind("25_000"), Kind::Int);
        assert_eq!(atom_kind("-0.5"), Kind::Float);
    }

    #[test]
    fn paths_edit_fields_lists_maps_and_defaults() {
        let schema = doc(r#"(seed: 1, physics: (width: 1.0, division_time: 10000.0),
                populations: [(name: "A", aspect_ratio: 2.0), (name: "B", aspect_ratio: 10.0)],
                stepper: Euler(dt: 0.005), stop: (cells: 25000, time: None),
                plugins: [droplet(counts: {"A": 25, "B": 25}, radius: 7.5)])"#);
        let mut n = doc(
            r#"(populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 10)], plugins: [droplet()])"#,
        );
        let v = |s: &str| parse_value(s).unwrap();
        set_path(&mut n, &schema, "populations.1.aspect_ratio", v("4")).unwrap();
        set_path(&mut n, &schema, "populations.A.aspect_ratio", v("3.5")).unwrap();
        set_path(&mut n, &schema, "plugins.0.droplet.counts.A", v("10")).unwrap();
        set_path(&mut n, &schema, "stepper.dt", v("0.02")).unwrap();
        set_path(&mut n, &schema, "physics.division_time", v("100")).unwrap();
        set_path(&mut n, &schema, "stop.time", v("2.5")).unwrap();
        let text = n.to_ron();
        assert!(text.contains(r#"(name: "B", aspect_ratio: 4)"#), "{text}");
        assert!(text.contains(r#"(name: "A", aspect_ratio: 3.5)"#), "{text}");
        // The map starts from the resolved default, so B keeps its 25.
        assert!(
            text.contains(r#"droplet(counts: {"A": 10, "B": 25})"#),
            "{text}"
        );
        assert!(text.contains("stepper: Euler(dt: 0.02)"), "{text}");
        assert!(
            text.contains("physics: (width: 1.0, division_time: 100)"),
            "{text}"
        );
        assert!(text.contains("stop: (cells: 25000, time: 2.5)"), "{text}");
        // Errors name the path and what is there.
        let e = set_path(&mut n, &schema, "populations.2.aspect_ratio", v("4")).unwrap_err();
        assert!(e.contains("`populations` has 2 entries"), "{e}");
        let e = set_path(&mut n, &schema, "physics.widht", v("4")).unwrap_err();
        assert!(e.contains("no field `widht`") && e.contains("width"), "{e}");
        let e = set_path(&mut n, &schema, "stop.cells", v("2.5")).unwrap_err();
        assert!(e.contains("`stop.cells` is an integer"), "{e}");
        let e = set_path(&mut n, &schema, "populations.1.aspect_ratio", v("\"x\"")).unwrap_err();
        assert!(e.contains("is a number"), "{e}");
        let e = set_path(&mut n, &schema, "plugins.0.droplet.counts.C", v("3")).unwrap_err();
        assert!(e.contains("no key `C`"), "{e}");
        let e = set_path(&mut n, &schema, "plugins.ring.radius", v("3")).unwrap_err();
        assert!(
            e.contains("no entry `ring`") && e.contains("droplet"),
            "{e}"
        );
    }
}
