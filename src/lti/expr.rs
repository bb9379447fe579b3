//! Arithmetic expressions of named parameters, as model files write matrix
//! entries: `"-ks/ms"`, `"-pi*n0*sqrt(2*Gd0*V)"`, `"2^-0.5"`.
//!
//! This file exists because a model entry must be evaluated at every point
//! of a sweep, and so must be parsed once into a tree whose names are already
//! resolved to parameter indices, with errors that say where the text is
//! wrong. Grammar (usual precedence; `^` binds tighter than unary minus and
//! is right-associative, so `-2^2 = -4` and `2^-1 = 0.5`):
//!
//! ```text
//!   expr  := term (('+' | '-') term)*
//!   term  := unary (('*' | '/') unary)*
//!   unary := ('-' | '+') unary | power
//!   power := atom ('^' unary)?
//!   atom  := number | name | func '(' expr ')' | '(' expr ')'
//!   func  := sqrt | exp | ln | sin | cos          constant: pi
//! ```
use std::collections::BTreeSet;
use std::fmt;

use crate::numeric::polynomial::Symbolic;

/// A parsed expression; parameters by index into the model's parameter list.
#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    Num(f64),
    Param(usize),
    Neg(Box<Expr>),
    Bin(BinOp, Box<Expr>, Box<Expr>),
    Call(Func, Box<Expr>),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

impl BinOp {
    /// The operator as the model-file language writes it.
    pub fn symbol(self) -> &'static str {
        match self {
            BinOp::Add => "+",
            BinOp::Sub => "-",
            BinOp::Mul => "*",
            BinOp::Div => "/",
            BinOp::Pow => "^",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Func {
    Sqrt,
    Exp,
    Ln,
    Sin,
    Cos,
}

impl Func {
    pub const ALL: [(&'static str, Func); 5] = [
        ("sqrt", Func::Sqrt),
        ("exp", Func::Exp),
        ("ln", Func::Ln),
        ("sin", Func::Sin),
        ("cos", Func::Cos),
    ];

    pub fn name(self) -> &'static str {
        Func::ALL
            .iter()
            .find(|(_, f)| *f == self)
            .map(|(n, _)| *n)
            .expect("every function is listed")
    }

    pub fn apply(self, x: f64) -> f64 {
        match self {
            Func::Sqrt => x.sqrt(),
            Func::Exp => x.exp(),
            Func::Ln => x.ln(),
            Func::Sin => x.sin(),
            Func::Cos => x.cos(),
        }
    }
}

/// Why an expression could not be parsed: what, and the byte offset in the
/// expression's text.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{message} (at character {} of `{text}`)", .at + 1)]
pub struct ExprError {
    pub text: String,
    pub at: usize,
    pub message: String,
}

impl Expr {
    /// Parse `text`, resolving names against `params` (the model's parameter
    /// names, in order). Unknown names are errors that list the known ones.
    pub fn parse(text: &str, params: &[String]) -> Result<Expr, ExprError> {
        let mut p = Parser {
            text,
            bytes: text.as_bytes(),
            at: 0,
            params,
            depth: 0,
        };
        let e = p.expr()?;
        p.skip_space();
        if p.at < p.bytes.len() {
            return Err(p.error(format!(
                "unexpected `{}`",
                &text[p.at..].chars().next().unwrap_or(' ')
            )));
        }
        Ok(e)
    }

    /// The value at parameter values `p` (IEEE arithmetic: a division by zero
    /// or `sqrt` of a negative gives ±∞ or NaN, which callers refuse).
    pub fn eval(&self, p: &[f64]) -> f64 {
        match self {
            Expr::Num(x) => *x,
            Expr::Param(i) => p[*i],
            Expr::Neg(e) => -e.eval(p),
            Expr::Bin(op, a, b) => {
                let (x, y) = (a.eval(p), b.eval(p));
                match op {
                    BinOp::Add => x + y,
                    BinOp::Sub => x - y,
                    BinOp::Mul => x * y,
                    BinOp::Div => x / y,
                    BinOp::Pow => pow(x, y),
                }
            }
            Expr::Call(f, e) => f.apply(e.eval(p)),
        }
    }

    /// The same tree evaluated exactly ([`Symbolic`]): `leaf` gives each
    /// parameter's value (a constant, or a variable of the expansion), and
    /// sub-trees of constants are computed as [`Expr::eval`] computes them.
    pub fn symbolic(&self, leaf: &dyn Fn(usize) -> Symbolic) -> Symbolic {
        match self {
            Expr::Num(x) => Symbolic::Const(*x),
            Expr::Param(i) => leaf(*i),
            Expr::Neg(e) => -e.symbolic(leaf),
            Expr::Bin(op, a, b) => {
                let (x, y) = (a.symbolic(leaf), b.symbolic(leaf));
                match op {
                    BinOp::Add => x + y,
                    BinOp::Sub => x - y,
                    BinOp::Mul => x * y,
                    BinOp::Div => x / y,
                    BinOp::Pow => x.pow(y, pow),
                }
            }
            Expr::Call(f, e) => e.symbolic(leaf).apply(f.name(), |x| f.apply(x)),
        }
    }

    /// The parameters the expression depends on.
    pub fn params(&self) -> BTreeSet<usize> {
        let mut out = BTreeSet::new();
        self.collect(&mut out);
        out
    }

    fn collect(&self, out: &mut BTreeSet<usize>) {
        match self {
            Expr::Num(_) => {}
            Expr::Param(i) => {
                out.insert(*i);
            }
            Expr::Neg(e) | Expr::Call(_, e) => e.collect(out),
            Expr::Bin(_, a, b) => {
                a.collect(out);
                b.collect(out);
            }
        }
    }

    /// This expression with every name at index `first` or above replaced by
    /// `defs[index − first]`: how a model file's `[definitions]` are inlined,
    /// so that everything downstream sees expressions of parameters only.
    pub fn inline(&self, first: usize, defs: &[Expr]) -> Expr {
        let go = |e: &Expr| Box::new(e.inline(first, defs));
        match self {
            Expr::Num(x) => Expr::Num(*x),
            Expr::Param(i) if *i >= first => defs[*i - first].clone(),
            Expr::Param(i) => Expr::Param(*i),
            Expr::Neg(e) => Expr::Neg(go(e)),
            Expr::Bin(op, a, b) => Expr::Bin(*op, go(a), go(b)),
            Expr::Call(f, e) => Expr::Call(*f, go(e)),
        }
    }

    /// Display with parameter names (fully parenthesised binary operations).
    pub fn display<'a>(&'a self, names: &'a [String]) -> impl fmt::Display + 'a {
        Shown { e: self, names }
    }
}

/// x^y, with integer powers by repeated multiplication (exact for small
/// integers, as other tools evaluate `x^2`).
pub fn pow(x: f64, y: f64) -> f64 {
    if y.fract() == 0.0 && y.abs() <= 64.0 {
        x.powi(y as i32)
    } else {
        x.powf(y)
    }
}

struct Shown<'a> {
    e: &'a Expr,
    names: &'a [String],
}

impl<'a> fmt::Display for Shown<'a> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sub = |e: &'a Expr| Shown {
            e,
            names: self.names,
        };
        match self.e {
            Expr::Num(x) => write!(f, "{x}"),
            Expr::Param(i) => write!(f, "{}", self.names[*i]),
            Expr::Neg(e) => write!(f, "-({})", sub(e)),
            Expr::Bin(op, a, b) => write!(f, "({} {} {})", sub(a), op.symbol(), sub(b)),
            Expr::Call(func, e) => write!(f, "{}({})", func.name(), sub(e)),
        }
    }
}

/// Nesting deeper than this is refused (a bounded recursion for any input).
const MAX_DEPTH: usize = 200;

struct Parser<'a> {
    text: &'a str,
    bytes: &'a [u8],
    at: usize,
    params: &'a [String],
    depth: usize,
}

impl Parser<'_> {
    fn error(&self, message: String) -> ExprError {
        ExprError {
            text: self.text.to_string(),
            at: self.at.min(self.text.len()),
            message,
        }
    }

    fn skip_space(&mut self) {
        while self.at < self.bytes.len() && self.bytes[self.at].is_ascii_whitespace() {
            self.at += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_space();
        self.bytes.get(self.at).copied()
    }

    fn eat(&mut self, c: u8) -> bool {
        if self.peek() == Some(c) {
            self.at += 1;
            true
        } else {
            false
        }
    }

    fn expr(&mut self) -> Result<Expr, ExprError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.error(format!("nested more than {MAX_DEPTH} deep")));
        }
        let mut e = self.term()?;
        loop {
            let op = match self.peek() {
                Some(b'+') => BinOp::Add,
                Some(b'-') => BinOp::Sub,
                _ => break,
            };
            self.at += 1;
            e = Expr::Bin(op, Box::new(e), Box::new(self.term()?));
        }
        self.depth -= 1;
        Ok(e)
    }

    fn term(&mut self) -> Result<Expr, ExprError> {
        let mut e = self.unary()?;
        loop {
            let op = match self.peek() {
                Some(b'*') => BinOp::Mul,
                Some(b'/') => BinOp::Div,
                _ => break,
            };
            self.at += 1;
            e = Expr::Bin(op, Box::new(e), Box::new(self.unary()?));
        }
        Ok(e)
    }

    fn unary(&mut self) -> Result<Expr, ExprError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(self.error(format!("nested more than {MAX_DEPTH} deep")));
        }
        let e = if self.eat(b'-') {
            Expr::Neg(Box::new(self.unary()?))
        } else if self.eat(b'+') {
            self.unary()?
        } else {
            self.power()?
        };
        self.depth -= 1;
        Ok(e)
    }

    fn power(&mut self) -> Result<Expr, ExprError> {
        let base = self.atom()?;
        if self.eat(b'^') {
            let exp = self.unary()?;
            return Ok(Expr::Bin(BinOp::Pow, Box::new(base), Box::new(exp)));
        }
        Ok(base)
    }

    fn atom(&mut self) -> Result<Expr, ExprError> {
        match self.peek() {
            None => {
                Err(self
                    .error("the expression ends early: a number, name or `(` is missing".into()))
            }
            Some(b'(') => {
                self.at += 1;
                let e = self.expr()?;
                if !self.eat(b')') {
                    return Err(self.error("`)` expected".into()));
                }
                Ok(e)
            }
            Some(c) if c.is_ascii_digit() || c == b'.' => self.number(),
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => self.name(),
            Some(_) => {
                let c = self.text[self.at..].chars().next().unwrap_or(' ');
                Err(self.error(format!(
                    "unexpected `{c}`: write numbers, parameter names, + - * / ^, parentheses and {}",
                    Func::ALL.map(|f| f.0).join(", ")
                )))
            }
        }
    }

    fn number(&mut self) -> Result<Expr, ExprError> {
        let start = self.at;
        let b = self.bytes;
        let digits = |at: &mut usize| {
            while *at < b.len() && b[*at].is_ascii_digit() {
                *at += 1;
            }
        };
        digits(&mut self.at);
        if self.at < b.len() && b[self.at] == b'.' {
            self.at += 1;
            digits(&mut self.at);
        }
        if self.at < b.len() && (b[self.at] == b'e' || b[self.at] == b'E') {
            let mark = self.at;
            self.at += 1;
            if self.at < b.len() && (b[self.at] == b'+' || b[self.at] == b'-') {
                self.at += 1;
            }
            let exp_start = self.at;
            digits(&mut self.at);
            if self.at == exp_start {
                self.at = mark;
                return Err(self.error("an exponent needs digits (write 1e-3)".into()));
            }
        }
        let s = &self.text[start..self.at];
        s.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(Expr::Num)
            .ok_or_else(|| {
                self.at = start;
                self.error(format!("`{s}` is not a finite number"))
            })
    }

    fn name(&mut self) -> Result<Expr, ExprError> {
        let start = self.at;
        while self.at < self.bytes.len()
            && (self.bytes[self.at].is_ascii_alphanumeric() || self.bytes[self.at] == b'_')
        {
            self.at += 1;
        }
        let name = &self.text[start..self.at];
        if let Some(i) = self.params.iter().position(|p| p == name) {
            return Ok(Expr::Param(i));
        }
        if let Some(&(_, f)) = Func::ALL.iter().find(|(n, _)| *n == name) {
            if !self.eat(b'(') {
                return Err(self.error(format!("`{name}` is a function: write {name}(…)")));
            }
            let arg = self.expr()?;
            if !self.eat(b')') {
                return Err(self.error("`)` expected".into()));
            }
            return Ok(Expr::Call(f, Box::new(arg)));
        }
        if name == "pi" {
            return Ok(Expr::Num(std::f64::consts::PI));
        }
        self.at = start;
        let known = if self.params.is_empty() {
            "there are no parameters".to_string()
        } else {
            format!("the parameters are {}", self.params.join(", "))
        };
        Err(self.error(format!(
            "unknown name `{name}`: {known} (and pi, {})",
            Func::ALL.map(|f| f.0).join(", ")
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["ks", "ms", "V", "Gd0", "n0"].map(String::from).to_vec()
    }

    fn val(text: &str) -> f64 {
        let p = [16000.0, 250.0, 20.0, 64e-6, 0.1];
        Expr::parse(text, &names()).unwrap().eval(&p)
    }

    #[test]
    fn precedence_and_associativity() {
        assert_eq!(val("1 + 2 * 3"), 7.0);
        assert_eq!(val("(1 + 2) * 3"), 9.0);
        assert_eq!(val("-2^2"), -4.0);
        assert_eq!(val("2^-1"), 0.5);
        assert_eq!(val("2^3^2"), 512.0);
        assert_eq!(val("8 / 4 / 2"), 1.0);
        assert_eq!(val("10 - 4 - 3"), 3.0);
        assert_eq!(val("--3"), 3.0);
        assert_eq!(val("+.5e1"), 5.0);
        assert_eq!(val("-ks/ms"), -64.0);
        let road = -std::f64::consts::PI * 0.1 * (2.0f64 * 64e-6 * 20.0).sqrt();
        assert_eq!(val("-pi*n0*sqrt(2*Gd0*V)"), road);
        assert!((val("ln(exp(2)) + sin(0) + cos(0)") - 3.0).abs() < 1e-15);
    }

    #[test]
    fn dependencies_are_the_names_used() {
        let e = Expr::parse("ks/ms + 2*ks", &names()).unwrap();
        assert_eq!(e.params().into_iter().collect::<Vec<_>>(), vec![0, 1]);
        assert!(Expr::parse("3*pi", &names()).unwrap().params().is_empty());
    }

    #[test]
    fn errors_say_what_and_where() {
        let cases = [
            ("ks/mss", "unknown name `mss`", 3),
            ("ks +", "ends early", 4),
            ("(ks", "`)` expected", 3),
            ("ks $ 2", "unexpected `$`", 3),
            ("sqrt 2", "is a function", 5),
            ("1e", "exponent", 1),
            ("ks ms", "unexpected `m`", 3),
            ("", "ends early", 0),
        ];
        for (text, what, at) in cases {
            let e = Expr::parse(text, &names()).unwrap_err();
            assert!(e.message.contains(what), "{text}: {e}");
            assert_eq!(e.at, at, "{text}: {e}");
        }
        let deep = "(".repeat(1000) + "1" + &")".repeat(1000);
        assert!(Expr::parse(&deep, &names()).is_err());
    }
}
