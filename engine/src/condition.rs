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
//! floats, short-circuit `&&`/`||`).
//!
//! A compiled condition is bound once per `wait_until` call to the values the
//! closure captured ([`Pred::bind`]): a captured number becomes a constant, a
//! captured device's property becomes the telemetry column or parameter it
//! names. The captured values cannot change while the script waits (no other
//! script code runs, and the native form assigns nothing), so each evaluation
//! is then only loads and comparisons ([`Bound::eval`]). Anything else, and any
//! captured value that is not what the compiled form expects (a variable that
//! is not a number, a property that is not numeric), falls back to calling
//! the closure in Rhai, which then also reports any error with its position.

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

/// A number a bound condition reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Source {
    /// A literal, or a captured number.
    Const(f64),
    /// A telemetry column of a device.
    Telemetry {
        /// Device index.
        device: usize,
        /// Column.
        channel: usize,
    },
    /// A parameter of a device.
    Param {
        /// Device index.
        device: usize,
        /// Parameter index.
        param: usize,
    },
}

/// What binding needs to know about the captured values.
pub trait Resolver {
    /// The number that property `prop` of the device handle in `value`
    /// reads; None when `value` is not a device handle or the property is
    /// not a number.
    fn number(&self, value: &Dynamic, prop: &str) -> Option<Source>;
    /// The device whose boolean property `prop` (only `stopped`) the handle
    /// in `value` names; None otherwise.
    fn stopped(&self, value: &Dynamic, prop: &str) -> Option<usize>;
}

/// What a bound condition reads at each evaluation.
pub trait State {
    /// Telemetry column `channel` of device `device`.
    fn telemetry(&self, device: usize, channel: usize) -> f64;
    /// Parameter `param` of device `device`.
    fn param(&self, device: usize, param: usize) -> f64;
    /// Device `device` is in its protective stop.
    fn stopped(&self, device: usize) -> bool;
}

/// A condition bound to its captured values (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub enum Bound {
    /// `a op b`.
    Cmp(Source, Op, Source),
    /// All of them (short-circuit).
    And(Vec<Bound>),
    /// Any of them (short-circuit).
    Or(Vec<Bound>),
    /// Negation.
    Not(Box<Bound>),
    /// A literal.
    Const(bool),
    /// A device is in its protective stop.
    Stopped(usize),
}

fn bind_operand(o: &Operand, args: &[Dynamic], r: &dyn Resolver) -> Option<Source> {
    match o {
        Operand::Const(x) => Some(Source::Const(*x)),
        Operand::Var(i) => {
            let d = args.get(*i)?;
            if let Some(x) = d.read_lock::<f64>() {
                Some(Source::Const(*x))
            } else {
                d.read_lock::<i64>().map(|i| Source::Const(*i as f64))
            }
        }
        Operand::Prop(i, name) => r.number(args.get(*i)?, name),
    }
}

impl Pred {
    /// Bind to the closure's curried `args`; None when a value is not what
    /// the compiled form expects (the caller then calls the closure). Every
    /// operand is bound, also those a short-circuit would not reach: one
    /// that cannot be leaves the whole condition to Rhai, which gives the
    /// same verdict.
    pub fn bind(&self, args: &[Dynamic], r: &dyn Resolver) -> Option<Bound> {
        let all = |ps: &[Pred]| {
            ps.iter()
                .map(|p| p.bind(args, r))
                .collect::<Option<Vec<_>>>()
        };
        Some(match self {
            Pred::Const(b) => Bound::Const(*b),
            Pred::Cmp(a, op, b) => {
                Bound::Cmp(bind_operand(a, args, r)?, *op, bind_operand(b, args, r)?)
            }
            Pred::Not(p) => Bound::Not(Box::new(p.bind(args, r)?)),
            Pred::And(ps) => Bound::And(all(ps)?),
            Pred::Or(ps) => Bound::Or(all(ps)?),
            Pred::Flag(i, name) => Bound::Stopped(r.stopped(args.get(*i)?, name)?),
        })
    }
}

fn read(s: Source, state: &impl State) -> f64 {
    match s {
        Source::Const(x) => x,
        Source::Telemetry { device, channel } => state.telemetry(device, channel),
        Source::Param { device, param } => state.param(device, param),
    }
}

impl State for crate::control::Snapshot {
    #[inline]
    fn telemetry(&self, device: usize, channel: usize) -> f64 {
        self.devices[device].telemetry[channel]
    }
    #[inline]
    fn param(&self, device: usize, param: usize) -> f64 {
        self.devices[device].params[param]
    }
    #[inline]
    fn stopped(&self, device: usize) -> bool {
        self.devices[device].stop.is_some()
    }
}

impl Bound {
    /// Evaluate on `state`.
    pub fn eval(&self, state: &impl State) -> bool {
        match self {
            Bound::Const(b) => *b,
            Bound::Cmp(a, op, b) => op.apply(read(*a, state), read(*b, state)),
            Bound::Not(p) => !p.eval(state),
            Bound::And(ps) => ps.iter().all(|p| p.eval(state)),
            Bound::Or(ps) => ps.iter().any(|p| p.eval(state)),
            Bound::Stopped(d) => state.stopped(*d),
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

    /// Device 7's `torque` is its telemetry column 2; device 7 can stop.
    struct Fake;
    impl Resolver for Fake {
        fn number(&self, v: &Dynamic, prop: &str) -> Option<Source> {
            (v.as_int().ok()? == 7 && prop == "torque").then_some(Source::Telemetry {
                device: 7,
                channel: 2,
            })
        }
        fn stopped(&self, v: &Dynamic, prop: &str) -> Option<usize> {
            (v.as_int().ok()? == 7 && prop == "stopped").then_some(7)
        }
    }

    /// Device 7 reads `torque` for column 2 and nothing else; `stop` is its state.
    struct Now {
        torque: f64,
        stop: bool,
    }
    impl State for Now {
        fn telemetry(&self, device: usize, channel: usize) -> f64 {
            assert_eq!((device, channel), (7, 2));
            self.torque
        }
        fn param(&self, _: usize, _: usize) -> f64 {
            unreachable!("no parameter is read")
        }
        fn stopped(&self, device: usize) -> bool {
            assert_eq!(device, 7);
            self.stop
        }
    }

    #[test]
    fn binds_captured_values_and_falls_back_on_unexpected_ones() {
        let c = compile("let k = 1; let r = 2.0; let f = || k.torque > r;");
        let p = &c[0].pred;
        let b = p
            .bind(&[Dynamic::from(7_i64), Dynamic::from(12.0)], &Fake)
            .expect("binds");
        assert_eq!(
            b,
            Bound::Cmp(
                Source::Telemetry {
                    device: 7,
                    channel: 2
                },
                Op::Gt,
                Source::Const(12.0)
            )
        );
        let now = |torque| Now {
            torque,
            stop: false,
        };
        assert!(b.eval(&now(12.5)));
        assert!(!b.eval(&now(12.0)));
        // NaN compares false, as in Rhai.
        assert!(!b.eval(&now(f64::NAN)));
        // An integer captured is compared as a float.
        let b = p
            .bind(&[Dynamic::from(7_i64), Dynamic::from(13_i64)], &Fake)
            .expect("binds");
        assert!(!b.eval(&now(12.5)));
        assert!(b.eval(&now(13.5)));
        // A captured string is not a number: Rhai decides (and reports).
        assert_eq!(
            p.bind(&[Dynamic::from(7_i64), Dynamic::from("x")], &Fake),
            None
        );
        // Not a device the resolver knows.
        assert_eq!(
            p.bind(&[Dynamic::from(8_i64), Dynamic::from(1.0)], &Fake),
            None
        );
        // Too few captured values.
        assert_eq!(p.bind(&[Dynamic::from(7_i64)], &Fake), None);
    }

    #[test]
    fn bound_logic_short_circuits_like_rhai() {
        let c = compile("let k = 1; let f = || !(k.torque < 3) && (k.stopped || k.torque > 10);");
        let b = c[0]
            .pred
            .bind(&[Dynamic::from(7_i64)], &Fake)
            .expect("binds");
        for (torque, stop, want) in [
            (1.0, true, false),
            (5.0, false, false),
            (5.0, true, true),
            (11.0, false, true),
        ] {
            assert_eq!(b.eval(&Now { torque, stop }), want, "{torque} {stop}");
        }
        // An operand a short-circuit would skip still has to bind.
        let c = compile("let k = 1; let f = || k.torque > 100 && k.angle > 1;");
        assert_eq!(c[0].pred.bind(&[Dynamic::from(7_i64)], &Fake), None);
    }
}
