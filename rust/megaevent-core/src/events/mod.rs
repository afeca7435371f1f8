//! Events in: borrowed `x, y, t, p` columns of any integer width ([`column`](mod@column)) and the fixed
//! time windows cut from them ([`window`]).

pub mod column;
pub mod window;
