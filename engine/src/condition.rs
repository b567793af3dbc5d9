//! Native evaluation of the common shape of `wait_until` conditions.
//!
//! A condition is evaluated at the script rate (100 Hz) for as long as a
//! protocol waits on it, and calling a Rhai closure costs about a
//! microsecond (each call builds fresh function-resolution caches). Most
//! conditions are comparisons of device telemetry or parameters with numbers:
//! `|| knee.torque > resistance`, `|| pelvis.xcom < -0.05 || pelvis.stopped`...
//! The closures of that shape — comparisons (`<`, `<=`, `>`, `>=`) between
//! device properties, captured variables and number literals, combined with
//! `&&`, `||` and `!` — are compiled here once per script and evaluated on the
//! snapshot directly, with the same result Rhai would give (numbers compared as
//! floats, short-circuit `&&`/`||`). Anything else, and any value that is not
//! what the compiled form expects at run time (a captured variable that is not
//! a number, a property that is not numeric), falls back to calling the
//! closure in Rhai, which then also reports any error with its position.

use std::collections::HashMap;

use rhai::{ASTNode, Dynamic, Expr, Module, Stmt, AST};

/// A comparison operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
}

impl Op {
    fn parse(name: &str) -> Option<Op> {
        Some(match name {
            "<" => Op::Lt,
            "<=" => Op::Le,
            ">" => Op::Gt,
            ">=" => Op::Ge,
            _ => return None,
        })
    }

    fn apply(self, a: f64, b: f64) -> bool {
        match self {
            Op::Lt => a < b,
            Op::Le => a <= b,
            Op::Gt => a > b,
            Op::Ge => a >= b,
        }
    }
}

/// A number in a compiled condition.
#[derive(Debug, Clone, PartialEq)]
pub enum Operand {
    /// A literal.
    Const(f64),
    /// A captured variable holding a number: the closure parameter index.
    Var(usize),
    /// A property of a captured device handle: parameter index and name.
    Prop(usize, String),
}

/// A compiled condition.
#[derive(Debug, Clone, PartialEq)]
pub enum Pred {
    /// `a op b`.
    Cmp(Operand, Op, Operand),
    /// All of them (short-circuit).
    And(Vec<Pred>),
    /// Any of them (short-circuit).
    Or(Vec<Pred>),
    /// Negation.
    Not(Box<Pred>),
    /// A literal.
    Const(bool),
    /// A boolean property of a captured device handle (e.g. `stopped`).
    Flag(usize, String),
}

/// A condition closure compiled: its parameter count (the captured
/// variables, which Rhai passes as curried arguments) and its predicate.
#[derive(Debug, Clone, PartialEq)]
pub struct Compiled {
    /// Number of parameters (all captured).
    pub params: usize,
    /// The predicate.
    pub pred: Pred,
}

fn operand(e: &Expr, params: &[String]) -> Option<Operand> {
    match e {
        Expr::FloatConstant(x, _) => Some(Operand::Const(**x)),
        Expr::IntegerConstant(i, _) => Some(Operand::Const(*i as f64)),
        Expr::Variable(v, _, _) => params.iter().position(|p| *p == v.1).map(Operand::Var),
        Expr::Dot(b, _, _) => match (&b.lhs, &b.rhs) {
            (Expr::Variable(v, _, _), Expr::Property(p, _)) => params
                .iter()
                .position(|x| *x == v.1)
                .map(|i| Operand::Prop(i, p.2.to_string())),
            _ => None,
        },
        _ => None,
    }
}

fn pred(e: &Expr, params: &[String]) -> Option<Pred> {
    match e {
        Expr::BoolConstant(b, _) => Some(Pred::Const(*b)),
        Expr::And(xs, _) => xs
            .iter()
            .map(|x| pred(x, params))
            .collect::<Option<Vec<_>>>()
            .map(Pred::And),
        Expr::Or(xs, _) => xs
            .iter()
            .map(|x| pred(x, params))
            .collect::<Option<Vec<_>>>()
            .map(Pred::Or),
        Expr::FnCall(call, _) => pred_call(call, params),
        Expr::Dot(..) => match operand(e, params)? {
            Operand::Prop(i, name) => Some(Pred::Flag(i, name)),
            _ => None,
        },
        _ => None,
    }
}

/// A call: `!p`, or a comparison of two operands.
fn pred_call(call: &rhai::FnCallExpr, params: &[String]) -> Option<Pred> {
    if !call.namespace.is_empty() {
        return None;
    }
    let name = call.name.as_str();
    match (name, call.args.as_slice()) {
        ("!", [x]) => pred(x, params).map(|p| Pred::Not(Box::new(p))),
        (_, [a, b]) => {
            let op = Op::parse(name)?;
            Some(Pred::Cmp(operand(a, params)?, op, operand(b, params)?))
        }
        _ => None,
    }
}

/// Compile every closure of `ast` whose body is one expression of the
/// supported shape (see the module docs), keyed by function name.
pub fn compile_all(ast: &AST) -> HashMap<String, Compiled> {
    let mut out = HashMap::new();
    for f in ast.iter_fn_def() {
        if !f.name.starts_with("anon$") {
            continue;
        }
        let params: Vec<String> = f.params.iter().map(|p| p.to_string()).collect();
        // Walk this function alone: an AST holding only it.
        let single = AST::new_from_module(Module::from([f.clone()]));
        let mut top = 0;
        let mut compiled = None;
        single.walk(&mut |path: &[ASTNode]| {
            if path.len() == 1 {
                top += 1;
                compiled = match path[0] {
                    ASTNode::Stmt(Stmt::Expr(e)) => pred(e, &params),
                    ASTNode::Stmt(Stmt::FnCall(call, _)) => pred_call(call, &params),
                    ASTNode::Expr(e) => pred(e, &params),
                    _ => None,
                };
            }
            true
        });
        if top == 1 {
            if let Some(pred) = compiled {
                out.insert(
                    f.name.to_string(),
                    Compiled {
                        params: params.len(),
                        pred,
                    },
                );
            }
        }
    }
    out
}

/// What the evaluation reads.
pub trait Reader {
    /// A numeric property of the device handle in `value`; None when `value`
    /// is not a device handle or the property is not a number.
    fn number(&self, value: &Dynamic, prop: &str) -> Option<f64>;
    /// A boolean property (e.g. `stopped`).
    fn flag(&self, value: &Dynamic, prop: &str) -> Option<bool>;
}

fn value(o: &Operand, args: &[Dynamic], r: &dyn Reader) -> Option<f64> {
    match o {
        Operand::Const(x) => Some(*x),
        Operand::Var(i) => {
            let d = args.get(*i)?;
            if let Some(x) = d.read_lock::<f64>() {
                Some(*x)
            } else {
                d.read_lock::<i64>().map(|i| *i as f64)
            }
        }
        Operand::Prop(i, name) => r.number(args.get(*i)?, name),
    }
}

impl Pred {
    /// Evaluate with the closure's curried `args`; None when a value is not
    /// what the compiled form expects (the caller then calls the closure).
    pub fn eval(&self, args: &[Dynamic], r: &dyn Reader) -> Option<bool> {
        match self {
            Pred::Const(b) => Some(*b),
            Pred::Cmp(a, op, b) => Some(op.apply(value(a, args, r)?, value(b, args, r)?)),
            Pred::Not(p) => p.eval(args, r).map(|b| !b),
            Pred::And(ps) => {
                for p in ps {
                    if !p.eval(args, r)? {
                        return Some(false);
                    }
                }
                Some(true)
            }
            Pred::Or(ps) => {
                for p in ps {
                    if p.eval(args, r)? {
                        return Some(true);
                    }
                }
                Some(false)
            }
            Pred::Flag(i, name) => r.flag(args.get(*i)?, name),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn compile(src: &str) -> Vec<Compiled> {
        let mut e = rhai::Engine::new();
        e.set_strict_variables(true);
        let ast = e.compile(src).unwrap();
        let mut v: Vec<_> = compile_all(&ast).into_values().collect();
        v.sort_by_key(|c| format!("{:?}", c.pred));
        v
    }

    #[test]
    fn the_common_shapes_compile() {
        let c = compile("let k = 1; let r = 2.0; let f = || k.torque > r;");
        assert_eq!(c.len(), 1);
        assert_eq!(
            c[0].pred,
            Pred::Cmp(Operand::Prop(0, "torque".into()), Op::Gt, Operand::Var(1))
        );
        let c = compile("let k = 1; let f = || k.angle <= 30 && !(k.x < -2.5) || k.stopped;");
        assert_eq!(c.len(), 1);
        assert!(matches!(&c[0].pred, Pred::Or(v) if v.len() == 2));
    }

    #[test]
    fn other_shapes_are_left_to_rhai() {
        for src in [
            "let k = 1; let f = || k.mode == \"position\";",
            "let k = 1; let f = || { let a = k.angle; a > 3 };",
            "let k = 1; let f = || abs(k.angle) > 3;",
            "let k = 1; let f = || k.angle + 1.0 > 3;",
        ] {
            assert!(compile(src).is_empty(), "{src}");
        }
    }

    struct Fake;
    impl Reader for Fake {
        fn number(&self, v: &Dynamic, prop: &str) -> Option<f64> {
            (v.as_int().ok()? == 7 && prop == "torque").then_some(12.5)
        }
        fn flag(&self, _: &Dynamic, _: &str) -> Option<bool> {
            Some(false)
        }
    }

    #[test]
    fn evaluates_like_rhai_and_falls_back_on_unexpected_values() {
        let c = compile("let k = 1; let r = 2.0; let f = || k.torque > r;");
        let p = &c[0].pred;
        assert_eq!(
            p.eval(&[Dynamic::from(7_i64), Dynamic::from(12.0)], &Fake),
            Some(true)
        );
        assert_eq!(
            p.eval(&[Dynamic::from(7_i64), Dynamic::from(13_i64)], &Fake),
            Some(false)
        );
        // A captured string is not a number: Rhai decides (and reports).
        assert_eq!(
            p.eval(&[Dynamic::from(7_i64), Dynamic::from("x")], &Fake),
            None
        );
        // Not a device the reader knows.
        assert_eq!(
            p.eval(&[Dynamic::from(8_i64), Dynamic::from(1.0)], &Fake),
            None
        );
        // NaN compares false, as in Rhai.
        assert_eq!(
            p.eval(&[Dynamic::from(7_i64), Dynamic::from(f64::NAN)], &Fake),
            Some(false)
        );
    }
}
