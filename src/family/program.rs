//! Expression programs: entries of a family's S(p) (and its noise column)
//! that are not polynomial in the swept parameters — `sqrt(ks*ms)`, `4^class`,
//! `sqrt(V)` — compiled to a small stack bytecode that the kernels evaluate
//! per point, and its CPU twin here.
//!
//! GPU twin: `shaders/parametric_system.wgsl`.
//!
//! A model file's entries are expression trees ([`crate::lti::expr::Expr`]).
//! When the family's polynomial identification fails, every entry that
//! depends on a swept parameter is compiled: sub-trees that depend on none are
//! folded to constants (at the model's nominal values), so a program holds
//! only what changes. The program of an entry *assigns* it; entries without a
//! program keep their nominal value. The kernels read the swept parameters
//! themselves (the family's variables are then z = p with centre 0, so
//! δ_k = p_k exactly): no per-point matrices are uploaded.
//!
//! Encoding: one `u32` per operation, `code | arg << 8`; constants in a table
//! of f64. Operations (the stack grows to at most [`MAX_STACK`]):
//!
//! ```text
//!   CONST i   push consts[i]         VAR k   push p_k
//!   ADD SUB MUL DIV                  pop y, pop x, push x ∘ y
//!   NEG SQRT EXP LN SIN COS          pop x, push f(x)
//!   POWI e    pop x, push x^(e − 64) (|e − 64| ≤ 64, by repeated squaring)
//!   POW       pop y, pop x, push x^y (an integer |y| ≤ 64 as POWI, else
//!             exp(y·ln x); the model's `Expr::eval` rule)
//! ```
//!
//! The CPU twin ([`Programs::run`]) uses Rust's `std` functions; the kernels
//! use their own f64 implementations (WGSL has no f64 transcendentals), which
//! agree to a few units in the last place (tests/model_programs.rs).
use serde::Serialize;

use crate::lti::expr::{BinOp, Expr, Func};

pub const OP_CONST: u32 = 0;
pub const OP_VAR: u32 = 1;
pub const OP_ADD: u32 = 2;
pub const OP_SUB: u32 = 3;
pub const OP_MUL: u32 = 4;
pub const OP_DIV: u32 = 5;
pub const OP_NEG: u32 = 6;
pub const OP_POWI: u32 = 7;
pub const OP_SQRT: u32 = 8;
pub const OP_EXP: u32 = 9;
pub const OP_LN: u32 = 10;
pub const OP_SIN: u32 = 11;
pub const OP_COS: u32 = 12;
pub const OP_POW: u32 = 13;

/// Deepest stack a program may need (the kernels' stack array).
pub const MAX_STACK: usize = 16;
/// Largest operand (24 bits).
const MAX_ARG: usize = (1 << 24) - 1;
/// Integer exponents with |e| ≤ this are `POWI` (as `Expr::eval` does).
const MAX_POWI: i32 = 64;

/// One entry's program: it assigns `target` (an index into S's entries, then
/// the noise column's) from `ops[start..start + len]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EntryProgram {
    pub target: u32,
    pub start: u32,
    pub len: u32,
}

/// Every program of a family.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Programs {
    pub entries: Vec<EntryProgram>,
    pub ops: Vec<u32>,
    pub consts: Vec<f64>,
}

/// How the compiler sees a leaf `Expr::Param(i)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Leaf {
    /// The swept parameter k (the program reads p_k).
    Swept(usize),
    /// A fixed value.
    Fixed(f64),
}

impl Programs {
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Whether any program uses a power or a transcendental function, which
    /// the kernels compile only when needed (`sqrt` is native and always
    /// there).
    pub fn uses_math(&self) -> bool {
        self.uses_math_below(usize::MAX)
    }

    /// Whether a program assigning an entry below `entries` uses a power or a
    /// transcendental function: the eigen kernel forms A alone, so a `^` in
    /// the noise column does not put the software exp/ln into its
    /// interpreter (on lavapipe that code, even unexecuted, costs the eigen
    /// kernel three quarters of its speed).
    pub fn uses_math_below(&self, entries: usize) -> bool {
        let math = |op: &u32| {
            let code = op & 0xFF;
            (OP_POWI..=OP_POW).contains(&code) && code != OP_SQRT
        };
        self.entries.iter().any(|e| {
            (e.target as usize) < entries
                && self.ops[e.start as usize..(e.start + e.len) as usize]
                    .iter()
                    .any(math)
        })
    }

    /// Compile `expr` as the program of entry `target`, if it depends on a
    /// swept parameter (returns false, adding nothing, if it does not).
    /// `leaf(i)` resolves `Expr::Param(i)`.
    pub fn add(
        &mut self,
        target: usize,
        expr: &Expr,
        leaf: &dyn Fn(usize) -> Leaf,
    ) -> Result<bool, String> {
        if !depends(expr, leaf) {
            return Ok(false);
        }
        let start = self.ops.len();
        let depth = self.emit(expr, leaf)?;
        if depth > MAX_STACK {
            return Err(format!(
                "the expression needs a stack of {depth} values; the kernels hold {MAX_STACK}: split it"
            ));
        }
        if self.ops.len() > u32::MAX as usize || self.consts.len() > MAX_ARG {
            return Err("the model's expressions are too large for the kernels".into());
        }
        self.entries.push(EntryProgram {
            target: target as u32,
            start: start as u32,
            len: (self.ops.len() - start) as u32,
        });
        Ok(true)
    }

    /// Emit `e`'s operations; returns the stack depth it needs.
    fn emit(&mut self, e: &Expr, leaf: &dyn Fn(usize) -> Leaf) -> Result<usize, String> {
        if !depends(e, leaf) {
            let v = fold(e, leaf);
            self.consts.push(v);
            self.ops
                .push(OP_CONST | ((self.consts.len() - 1) as u32) << 8);
            return Ok(1);
        }
        Ok(match e {
            Expr::Num(_) => unreachable!("a number depends on nothing"),
            Expr::Param(i) => match leaf(*i) {
                Leaf::Swept(k) if k <= MAX_ARG => {
                    self.ops.push(OP_VAR | (k as u32) << 8);
                    1
                }
                _ => return Err("too many swept parameters".into()),
            },
            Expr::Neg(x) => {
                let d = self.emit(x, leaf)?;
                self.ops.push(OP_NEG);
                d
            }
            Expr::Call(f, x) => {
                let d = self.emit(x, leaf)?;
                self.ops.push(match f {
                    Func::Sqrt => OP_SQRT,
                    Func::Exp => OP_EXP,
                    Func::Ln => OP_LN,
                    Func::Sin => OP_SIN,
                    Func::Cos => OP_COS,
                });
                d
            }
            Expr::Bin(BinOp::Pow, x, y) if !depends(y, leaf) => {
                let p = fold(y, leaf);
                let d = self.emit(x, leaf)?;
                if p.fract() == 0.0 && p.abs() <= f64::from(MAX_POWI) {
                    self.ops.push(OP_POWI | ((p as i32 + MAX_POWI) as u32) << 8);
                    d
                } else {
                    self.consts.push(p);
                    self.ops
                        .push(OP_CONST | ((self.consts.len() - 1) as u32) << 8);
                    self.ops.push(OP_POW);
                    d.max(2)
                }
            }
            Expr::Bin(op, x, y) => {
                let dx = self.emit(x, leaf)?;
                let dy = self.emit(y, leaf)?;
                self.ops.push(match op {
                    BinOp::Add => OP_ADD,
                    BinOp::Sub => OP_SUB,
                    BinOp::Mul => OP_MUL,
                    BinOp::Div => OP_DIV,
                    BinOp::Pow => OP_POW,
                });
                dx.max(dy + 1)
            }
        })
    }

    /// Run every program at swept values `p`, assigning the targets below
    /// `out.len()` (the CPU twin of the kernels' interpreter).
    pub fn run(&self, p: &[f64], out: &mut [f64]) {
        let mut stack = [0.0f64; MAX_STACK];
        for e in &self.entries {
            if e.target as usize >= out.len() {
                continue;
            }
            let mut top = 0usize;
            for &op in &self.ops[e.start as usize..(e.start + e.len) as usize] {
                let (code, arg) = (op & 0xFF, (op >> 8) as usize);
                match code {
                    OP_CONST => {
                        stack[top] = self.consts[arg];
                        top += 1;
                    }
                    OP_VAR => {
                        stack[top] = p[arg];
                        top += 1;
                    }
                    OP_ADD | OP_SUB | OP_MUL | OP_DIV | OP_POW => {
                        let (x, y) = (stack[top - 2], stack[top - 1]);
                        top -= 1;
                        stack[top - 1] = match code {
                            OP_ADD => x + y,
                            OP_SUB => x - y,
                            OP_MUL => x * y,
                            OP_DIV => x / y,
                            _ => crate::lti::expr::pow(x, y),
                        };
                    }
                    _ => {
                        let x = stack[top - 1];
                        stack[top - 1] = match code {
                            OP_NEG => -x,
                            OP_POWI => x.powi(arg as i32 - MAX_POWI),
                            OP_SQRT => x.sqrt(),
                            OP_EXP => x.exp(),
                            OP_LN => x.ln(),
                            OP_SIN => x.sin(),
                            _ => x.cos(),
                        };
                    }
                }
            }
            out[e.target as usize] = stack[0];
        }
    }

    /// Check the encoding against `n_vars` swept parameters and `entries`
    /// targets: known codes, operands in range, a stack that never under- or
    /// overflows and ends with one value.
    pub fn check(&self, n_vars: usize, entries: usize) -> Result<(), String> {
        for (i, e) in self.entries.iter().enumerate() {
            if e.target as usize >= entries {
                return Err(format!(
                    "program {i} assigns entry {} of {entries}",
                    e.target
                ));
            }
            let end = e.start as usize + e.len as usize;
            if end > self.ops.len() {
                return Err(format!("program {i} runs past the operations"));
            }
            let mut top = 0usize;
            for &op in &self.ops[e.start as usize..end] {
                let (code, arg) = (op & 0xFF, (op >> 8) as usize);
                let (pops, ok) = match code {
                    OP_CONST => (0, arg < self.consts.len()),
                    OP_VAR => (0, arg < n_vars),
                    OP_ADD | OP_SUB | OP_MUL | OP_DIV | OP_POW => (2, true),
                    OP_POWI => (1, arg <= 2 * MAX_POWI as usize),
                    OP_NEG | OP_SQRT | OP_EXP | OP_LN | OP_SIN | OP_COS => (1, true),
                    _ => (0, false),
                };
                if !ok || top < pops {
                    return Err(format!("program {i}: bad operation {op:#x}"));
                }
                top = top - pops + 1;
                if top > MAX_STACK {
                    return Err(format!("program {i} overflows the stack"));
                }
            }
            if top != 1 {
                return Err(format!("program {i} leaves {top} values"));
            }
        }
        if self.consts.iter().any(|c| !c.is_finite()) {
            return Err("a program constant is not finite".into());
        }
        Ok(())
    }
}

/// Whether `e` depends on a swept parameter.
fn depends(e: &Expr, leaf: &dyn Fn(usize) -> Leaf) -> bool {
    match e {
        Expr::Num(_) => false,
        Expr::Param(i) => matches!(leaf(*i), Leaf::Swept(_)),
        Expr::Neg(x) | Expr::Call(_, x) => depends(x, leaf),
        Expr::Bin(_, x, y) => depends(x, leaf) || depends(y, leaf),
    }
}

/// The value of an expression that depends on no swept parameter.
fn fold(e: &Expr, leaf: &dyn Fn(usize) -> Leaf) -> f64 {
    let values = |i: usize| match leaf(i) {
        Leaf::Fixed(v) => v,
        Leaf::Swept(_) => f64::NAN,
    };
    substitute(e, &values).eval(&[])
}

/// `e` with every parameter replaced by its value.
fn substitute(e: &Expr, value: &dyn Fn(usize) -> f64) -> Expr {
    match e {
        Expr::Num(x) => Expr::Num(*x),
        Expr::Param(i) => Expr::Num(value(*i)),
        Expr::Neg(x) => Expr::Neg(Box::new(substitute(x, value))),
        Expr::Call(f, x) => Expr::Call(*f, Box::new(substitute(x, value))),
        Expr::Bin(op, x, y) => Expr::Bin(
            *op,
            Box::new(substitute(x, value)),
            Box::new(substitute(y, value)),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Expr {
        let names: Vec<String> = ["ks", "ms", "V"].iter().map(|s| s.to_string()).collect();
        Expr::parse(text, &names).unwrap()
    }

    #[test]
    fn programs_evaluate_as_the_expression_does() {
        // ks and V swept (p = [ks, V]), ms fixed at 250.
        let leaf = |i: usize| match i {
            0 => Leaf::Swept(0),
            1 => Leaf::Fixed(250.0),
            _ => Leaf::Swept(1),
        };
        let cases = [
            "sqrt(ks*ms)",
            "-pi*0.1*sqrt(2*16e-6*4^1.5*V)",
            "ks/ms - exp(-V/10) + ln(ks)*sin(V)*cos(ks/1e4)",
            "(ks/ms)^2 - V^-3 + V^0.5 + 2^V",
            "-(ks + 1)*(V - ms)/(ks*V)",
        ];
        let mut progs = Programs::default();
        for (t, text) in cases.iter().enumerate() {
            assert!(progs.add(t, &parse(text), &leaf).unwrap(), "{text}");
        }
        // An entry with no swept parameter gets no program.
        assert!(!progs.add(9, &parse("ms*2"), &leaf).unwrap());
        progs.check(2, cases.len()).unwrap();
        for p in [[16000.0, 20.0], [4000.0, 3.5], [1e5, 44.0]] {
            let mut out = vec![0.0; cases.len()];
            progs.run(&p, &mut out);
            for (t, text) in cases.iter().enumerate() {
                let want = parse(text).eval(&[p[0], 250.0, p[1]]);
                assert!(
                    (out[t] - want).abs() <= 1e-14 * want.abs(),
                    "{text} at {p:?}: {} vs {want}",
                    out[t]
                );
            }
        }
        // A malformed program is caught before any kernel sees it.
        let mut bad = progs.clone();
        bad.ops[0] = OP_ADD;
        assert!(bad.check(2, cases.len()).is_err());
        assert!(
            progs.check(1, cases.len()).is_err(),
            "VAR 1 with one variable"
        );
    }

    #[test]
    fn the_math_a_kernel_needs_is_that_of_its_entries() {
        let leaf = |i: usize| match i {
            0 => Leaf::Swept(0),
            1 => Leaf::Fixed(250.0),
            _ => Leaf::Swept(1),
        };
        let mut progs = Programs::default();
        progs.add(0, &parse("sqrt(ks/ms)"), &leaf).unwrap();
        progs.add(3, &parse("-V/ms"), &leaf).unwrap();
        assert!(!progs.uses_math(), "sqrt is native");
        progs.add(7, &parse("sqrt(2*4^V)"), &leaf).unwrap();
        assert!(progs.uses_math());
        assert!(!progs.uses_math_below(7), "entries 0..7 use no pow");
        assert!(progs.uses_math_below(8));
    }
}
