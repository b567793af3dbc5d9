//! The static scan of a protocol's AST: every `device("…")` and `param("…")`
//! with a literal name, and the constant arguments of `param()` calls, so
//! that unknown names and out-of-range `--set` values are refused before
//! anything moves.

use rhai::{Map, Position, AST};

use super::number;

/// What a static scan of the AST found: every `device("…")` and `param("…")`
/// with a literal name, so that unknown names are reported before any motion.
#[derive(Debug, Default, Clone)]
pub struct Scan {
    /// Device names with their positions.
    pub devices: Vec<(String, Position)>,
    /// Parameter names with their positions.
    pub params: Vec<(String, Position)>,
    /// What each literal `param()` call declares, where its arguments are
    /// constants: so that a `--set` is checked before any motion.
    pub param_literals: Vec<ParamLiteral>,
}

/// A `param(name, default, #{ min, max })` call's constant arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamLiteral {
    /// The parameter's name.
    pub name: String,
    /// Where it is declared.
    pub pos: Position,
    /// The default is a whole number (the parameter takes whole numbers).
    pub whole: bool,
    /// `min`, when the options are constants.
    pub min: Option<f64>,
    /// `max`, when the options are constants.
    pub max: Option<f64>,
    /// `unit`, when the options are constants (else empty).
    pub unit: String,
}

impl ParamLiteral {
    /// Why `value` cannot be given to this parameter, if it cannot.
    pub fn refuse(&self, value: f64) -> Option<String> {
        let name = &self.name;
        if self.whole && value.fract() != 0.0 {
            return Some(format!(
                "--set {name}={value}: {name} takes whole numbers (its default is one)"
            ));
        }
        // A dimensionless "1" is not worth saying.
        let unit = if self.unit == "1" {
            ""
        } else {
            self.unit.as_str()
        };
        let range = match (self.min, self.max) {
            (Some(a), Some(b)) if value < a || value > b => format!("{a} to {b} {unit}"),
            (Some(a), None) if value < a => format!("at least {a} {unit}"),
            (None, Some(b)) if value > b => format!("at most {b} {unit}"),
            _ => return None,
        };
        Some(format!(
            "--set {name}={value} is out of range: {name} accepts {}",
            range.trim_end()
        ))
    }
}

/// Walk the AST for literal `device()` and `param()` calls.
pub fn scan(ast: &AST) -> Scan {
    use rhai::{ASTNode, Expr};
    let mut s = Scan::default();
    ast.walk(&mut |path: &[ASTNode]| {
        if let Some(ASTNode::Expr(Expr::FnCall(call, pos))) = path.last() {
            let target = match call.name.as_str() {
                "device" => Some(&mut s.devices),
                "param" => Some(&mut s.params),
                _ => None,
            };
            if let (Some(list), Some(Expr::StringConstant(name, _))) = (target, call.args.first()) {
                list.push((name.to_string(), *pos));
                if call.name.as_str() == "param" {
                    if let Some(lit) = param_literal(name, *pos, &call.args[1..]) {
                        s.param_literals.push(lit);
                    }
                }
            }
        }
        true
    });
    s
}

/// The constant arguments of a `param(name, default[, options])` call
/// (those after the name); none when the default is not a constant number.
fn param_literal(name: &str, pos: Position, args: &[rhai::Expr]) -> Option<ParamLiteral> {
    let default = args.first()?.get_literal_value(None)?;
    if !(default.is_int() || default.is_float()) {
        return None;
    }
    let opts = args
        .get(1)
        .and_then(|e| e.get_literal_value(None))
        .and_then(|d| d.try_cast::<Map>());
    let bound = |k: &str| opts.as_ref().and_then(|m| m.get(k)).and_then(number);
    Some(ParamLiteral {
        name: name.to_string(),
        pos,
        whole: default.is_int(),
        min: bound("min"),
        max: bound("max"),
        unit: opts
            .as_ref()
            .and_then(|m| m.get("unit"))
            .map(|u| u.to_string())
            .unwrap_or_default(),
    })
}
