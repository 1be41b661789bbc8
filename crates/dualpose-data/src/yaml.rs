//! The YAML subset of the LineMOD / BOP annotation files: block mappings and sequences by
//! indentation (a sequence may sit at its key's indentation), `- key: value` items, scalars
//! (numbers, plain or quoted strings), one-line flow sequences `[a, b, c]` and one-line flow
//! mappings `{k: v, ...}` of those. Anything else (anchors, nested or multi-line flow collections,
//! block scalars) is an error with its line number.

/// A parsed value.
#[derive(Debug, Clone, PartialEq)]
pub enum Yaml {
    /// Empty value.
    Null,
    /// A number.
    Number(f64),
    /// Any other scalar.
    Str(String),
    /// A sequence.
    Seq(Vec<Yaml>),
    /// A mapping in file order.
    Map(Vec<(String, Yaml)>),
}

impl Yaml {
    /// The value of `key` in a mapping.
    pub fn get(&self, key: &str) -> Option<&Yaml> {
        match self {
            Self::Map(items) => items.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    /// The number, if this is one.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Number(v) => Some(*v),
            _ => None,
        }
    }

    /// Numbers of a flow or block sequence.
    pub fn numbers(&self) -> Option<Vec<f64>> {
        match self {
            Self::Seq(items) => items.iter().map(Yaml::as_f64).collect(),
            _ => None,
        }
    }
}

struct Line<'a> {
    number: usize,
    indent: usize,
    text: &'a str,
}

fn strip_comment(text: &str) -> &str {
    let mut quote = None;
    for (i, c) in text.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '#') if i == 0 || text[..i].ends_with(' ') => return text[..i].trim_end(),
            _ => {}
        }
    }
    text.trim_end()
}

fn scalar(text: &str, line: usize) -> Result<Yaml, String> {
    let t = text.trim();
    if t.is_empty() || t == "~" || t == "null" {
        return Ok(Yaml::Null);
    }
    if t.starts_with('[') {
        let inner = t
            .strip_prefix('[')
            .and_then(|s| s.strip_suffix(']'))
            .ok_or_else(|| format!("line {line}: a flow sequence must close on its line"))?;
        if inner.contains('[') || inner.contains('{') {
            return Err(format!(
                "line {line}: nested flow collections are not supported"
            ));
        }
        if inner.trim().is_empty() {
            return Ok(Yaml::Seq(Vec::new()));
        }
        return inner
            .split(',')
            .map(|s| scalar(s, line))
            .collect::<Result<_, _>>()
            .map(Yaml::Seq);
    }
    if let Some(inner) = t.strip_prefix('{') {
        let inner = inner
            .strip_suffix('}')
            .ok_or_else(|| format!("line {line}: a flow mapping must close on its line"))?;
        let mut items = Vec::new();
        for part in split_top_level(inner) {
            let part = part.trim();
            if part.is_empty() {
                continue;
            }
            let (key, value) = part.split_once(':').ok_or_else(|| {
                format!("line {line}: `{part}` in a flow mapping is not `key: value`")
            })?;
            if value.trim_start().starts_with('{') {
                return Err(format!(
                    "line {line}: nested flow collections are not supported"
                ));
            }
            items.push((key.trim().to_string(), scalar(value, line)?));
        }
        return Ok(Yaml::Map(items));
    }
    if t.starts_with('&') || t.starts_with('*') || t.starts_with('|') || t.starts_with('>') {
        return Err(format!(
            "line {line}: `{t}` uses YAML beyond the supported subset"
        ));
    }
    if let Some(q) = t.strip_prefix('"').and_then(|s| s.strip_suffix('"')) {
        return Ok(Yaml::Str(q.to_string()));
    }
    if let Some(q) = t.strip_prefix('\'').and_then(|s| s.strip_suffix('\'')) {
        return Ok(Yaml::Str(q.to_string()));
    }
    Ok(t.parse::<f64>()
        .map_or_else(|_| Yaml::Str(t.to_string()), Yaml::Number))
}

/// Splits at the commas outside brackets.
fn split_top_level(text: &str) -> Vec<&str> {
    let mut parts = Vec::new();
    let (mut depth, mut start) = (0i32, 0);
    for (i, c) in text.char_indices() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&text[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&text[start..]);
    parts
}

/// Splits `key: rest` (the colon followed by a space or the end).
fn key_value(text: &str) -> Option<(&str, &str)> {
    if text.starts_with('[') || text.starts_with('"') || text.starts_with('\'') {
        return None;
    }
    let i = text
        .find(": ")
        .or_else(|| text.strip_suffix(':').map(|s| s.len()))?;
    Some((text[..i].trim(), text[i + 1..].trim()))
}

struct Parser<'a> {
    lines: Vec<Line<'a>>,
    pos: usize,
}

impl Parser<'_> {
    fn block(&mut self) -> Result<Yaml, String> {
        let Some(line) = self.lines.get(self.pos) else {
            return Ok(Yaml::Null);
        };
        if line.text == "-" || line.text.starts_with("- ") {
            self.sequence(line.indent)
        } else {
            self.mapping(line.indent, None)
        }
    }

    fn value_after_key(&mut self, rest: &str, indent: usize, line: usize) -> Result<Yaml, String> {
        if !rest.is_empty() {
            return scalar(rest, line);
        }
        match self.lines.get(self.pos) {
            Some(next) if next.indent > indent => self.block(),
            Some(next)
                if next.indent == indent && (next.text == "-" || next.text.starts_with("- ")) =>
            {
                self.sequence(indent)
            }
            _ => Ok(Yaml::Null),
        }
    }

    /// A mapping at `indent`; `first` is a pair already split off a `- key: value` line.
    fn mapping(
        &mut self,
        indent: usize,
        first: Option<(String, String, usize)>,
    ) -> Result<Yaml, String> {
        let mut items = Vec::new();
        if let Some((key, rest, number)) = first {
            let value = self.value_after_key(&rest, indent, number)?;
            items.push((key, value));
        }
        while let Some(line) = self.lines.get(self.pos) {
            if line.indent < indent || (line.indent == indent && line.text.starts_with("- ")) {
                break;
            }
            if line.indent > indent {
                return Err(format!("line {}: unexpected indentation", line.number));
            }
            let number = line.number;
            let (key, rest) = key_value(line.text)
                .ok_or_else(|| format!("line {number}: expected `key: value`"))?;
            let (key, rest) = (key.to_string(), rest.to_string());
            self.pos += 1;
            let value = self.value_after_key(&rest, indent, number)?;
            if items.iter().any(|(k, _)| *k == key) {
                return Err(format!("line {number}: duplicate key `{key}`"));
            }
            items.push((key, value));
        }
        Ok(Yaml::Map(items))
    }

    fn sequence(&mut self, indent: usize) -> Result<Yaml, String> {
        let mut items = Vec::new();
        while let Some(line) = self.lines.get(self.pos) {
            if line.indent != indent || !(line.text == "-" || line.text.starts_with("- ")) {
                if line.indent > indent {
                    return Err(format!("line {}: unexpected indentation", line.number));
                }
                break;
            }
            let number = line.number;
            let item = line.text[1..].trim_start();
            let item_indent = indent + (line.text.len() - item.len());
            self.pos += 1;
            if item.is_empty() {
                match self.lines.get(self.pos) {
                    Some(next) if next.indent > indent => items.push(self.block()?),
                    _ => items.push(Yaml::Null),
                }
            } else if let Some((key, rest)) = key_value(item) {
                let first = Some((key.to_string(), rest.to_string(), number));
                items.push(self.mapping(item_indent, first)?);
            } else {
                items.push(scalar(item, number)?);
            }
        }
        Ok(Yaml::Seq(items))
    }
}

/// Parses a document of the supported subset.
pub fn parse_yaml(text: &str) -> Result<Yaml, String> {
    let mut lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        if raw.contains('\t') && raw.trim_start().len() != raw.trim_start_matches('\t').len() {
            return Err(format!("line {}: tab indentation", i + 1));
        }
        let content = strip_comment(raw);
        let trimmed = content.trim_start();
        if trimmed.is_empty() || trimmed == "---" {
            continue;
        }
        lines.push(Line {
            number: i + 1,
            indent: content.len() - trimmed.len(),
            text: trimmed,
        });
    }
    if lines.is_empty() {
        return Ok(Yaml::Null);
    }
    let mut parser = Parser { lines, pos: 0 };
    let value = parser.block()?;
    if let Some(line) = parser.lines.get(parser.pos) {
        return Err(format!(
            "line {}: unexpected content `{}`",
            line.number, line.text
        ));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linemod_shapes() {
        let gt = "0:\n- cam_R_m2c: [1.0, 0, 0, 0, 1, 0, 0, 0, 1]\n  cam_t_m2c: [-105.3, -117.5, 1014.8]\n  obj_bb: [244, 150, 44, 58]\n  obj_id: 1\n- cam_R_m2c: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n  obj_id: 2 # comment\n1:\n  - obj_id: 3\n";
        let v = parse_yaml(gt).unwrap();
        let frame0 = v.get("0").unwrap();
        let Yaml::Seq(items) = frame0 else {
            panic!("{frame0:?}")
        };
        assert_eq!(items.len(), 2);
        assert_eq!(
            items[0].get("cam_t_m2c").unwrap().numbers().unwrap()[2],
            1014.8
        );
        assert_eq!(items[1].get("obj_id").unwrap().as_f64(), Some(2.0));
        assert_eq!(
            v.get("1").unwrap(),
            &Yaml::Seq(vec![Yaml::Map(vec![("obj_id".into(), Yaml::Number(3.0))])])
        );
        let info = "0: {cam_K: [1, 2], depth_scale: 1.0}\n";
        let i = parse_yaml(info).unwrap();
        assert_eq!(
            i.get("0").unwrap().get("cam_K").unwrap().numbers().unwrap(),
            vec![1.0, 2.0]
        );
        assert!(
            parse_yaml("0: {a: {b: 1}}\n")
                .unwrap_err()
                .contains("nested")
        );
        assert!(parse_yaml("a: &x 1\n").unwrap_err().contains("subset"));
        let models = "1:\n  diameter: 102.099\n  min_x: -37.9\n  name: 'ape'\n";
        let m = parse_yaml(models).unwrap();
        assert_eq!(
            m.get("1").unwrap().get("diameter").unwrap().as_f64(),
            Some(102.099)
        );
        assert_eq!(
            m.get("1").unwrap().get("name").unwrap(),
            &Yaml::Str("ape".into())
        );
        assert!(
            parse_yaml("a: 1\n   b: 2\n")
                .unwrap_err()
                .contains("line 2")
        );
        assert!(parse_yaml("a: [1, 2\n").unwrap_err().contains("close"));
        assert!(
            parse_yaml("a: 1\na: 2\n")
                .unwrap_err()
                .contains("duplicate")
        );
    }
}
