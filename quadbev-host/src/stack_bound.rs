//! A static bound on a bare-metal Thumb (Cortex-M) firmware's stack, from its disassembly
//! (`arm-none-eabi-objdump -d`) and the words of its data sections (`objdump -s`): what the
//! firmware can need at most, where stack painting measures what one run needed.
//!
//! **Frames.** A function's frame is the sum of every stack-pointer decrement in its body:
//! `push`, `vpush`, `stmdb sp!`, `str rX, [sp, #-N]!`, `sub sp, #N`, `sub sp, rX` with `rX`
//! a constant just built (`movw`/`movt`/`mov`), and a realignment (`sub rX, sp, #N`,
//! `bfc`/`bic`, `mov sp, rX`: `N` plus the alignment's slack). Increments (`pop`, `add sp`,
//! `mov sp, r7`) are ignored, so the sum is at least the deepest point of any path through
//! the body (LLVM reserves a function's call frames in its prologue; a loop that decrements
//! would need `alloca`, which Rust does not emit). Any other write to `sp` is an error: the
//! bound is sound or it is refused.
//!
//! **Calls.** `bl`/`blx` to a label, and `b` to another function (a tail call), are edges. An
//! indirect call (`blx rN`, `bx rN` other than `bx lr`, a write to `pc` other than a return)
//! may reach any *address-taken* function: one that a relocation other than a call or jump
//! names, in a loaded section other than the vector table (`objdump -r` of an ELF linked with
//! `--emit-relocs`: vtables, function pointers in literal pools and `movw`/`movt` pairs). The
//! bound of a function is its frame plus the largest bound of what it calls.
//!
//! **Recursion.** Indirect calls make cycles where the code has none (any `dyn Write` call
//! reaches every address-taken function) and `core::fmt` recurses for real (a `Display` that
//! formats with `write!`). Each strongly connected component of the call graph is bounded with
//! the caller's recursion limit `r`: no function of it on the stack more than `r` times, so
//! the component costs at most `r` times the sum of its frames, plus the deepest bound of what
//! it calls outside itself. With `r = 0` a cycle is an error that names it.
//!
//! **Exceptions** (the caller's choice of roots): each handler that may preempt adds its bound
//! and the hardware's exception frame ([`EXCEPTION_FRAME_FP`]: 26 words with the FPU's lazy
//! context, plus a word of alignment).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::error::{Error, Result};

/// Bytes the Cortex-M pushes on an exception with a floating-point context: 8 basic words,
/// 18 of FP state (S0-S15, FPSCR, a reserved word) and up to one word of 8-byte alignment.
pub const EXCEPTION_FRAME_FP: u64 = (8 + 18 + 1) * 4;

/// One function of the disassembly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Function {
    /// Its symbol, as objdump prints it.
    pub name: String,
    /// Its start address (Thumb bit clear).
    pub addr: u64,
    /// Its frame: the sum of its stack-pointer decrements, bytes.
    pub frame: u64,
    /// Addresses it branches to or calls outside its own body (direct calls, tail calls).
    pub calls: BTreeSet<u64>,
    /// Whether it calls through a register.
    pub indirect: bool,
}

/// A parsed firmware: its functions and the ones whose address is taken.
#[derive(Debug, Clone, Default)]
pub struct Program {
    /// The functions, by start address.
    pub functions: BTreeMap<u64, Function>,
    /// Start addresses of the functions an indirect call may reach.
    pub address_taken: BTreeSet<u64>,
}

/// A bound and the path that reaches it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Bound {
    /// Bytes of stack at most.
    pub bytes: u64,
    /// The deepest call chain: (function, its frame), outermost first.
    pub path: Vec<(String, u64)>,
}

/// The whole firmware's bound: the thread root's plus each exception root's with its frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FirmwareBound {
    /// The thread-mode root's bound (e.g. `Reset`).
    pub main: Bound,
    /// Each exception handler's bound, without the hardware frame.
    pub exceptions: Vec<(String, Bound)>,
    /// Bytes at most: `main` plus every handler's bound and [`EXCEPTION_FRAME_FP`].
    pub bytes: u64,
    /// Functions parsed, and how many are address-taken.
    pub functions: (usize, usize),
}

/// Condition-code suffixes of Thumb-2 mnemonics.
const CONDS: [&str; 16] = [
    "eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le",
];

/// A mnemonic without its width qualifier (`.w`, `.n`) and, when what remains is `base`
/// followed by a condition code, without the condition.
fn base_of<'a>(m: &'a str, bases: &[&str]) -> Option<&'a str> {
    let m = m
        .strip_suffix(".w")
        .or_else(|| m.strip_suffix(".n"))
        .unwrap_or(m);
    bases.iter().find_map(|&b| {
        let rest = m.strip_prefix(b)?;
        (rest.is_empty() || CONDS.contains(&rest)).then_some(&m[..b.len()])
    })
}

/// Registers in a `{...}` list: ranges (`r4-r7`, `d8-d15`) counted, `(regs, bytes per reg)`.
fn reg_list(ops: &str) -> Option<(u64, u64)> {
    let inner = ops.split_once('{')?.1.split_once('}')?.0;
    let (mut n, mut size) = (0u64, 4u64);
    for r in inner.split(',').map(str::trim).filter(|r| !r.is_empty()) {
        if r.starts_with('d') {
            size = 8;
        }
        n += match r.split_once('-') {
            Some((a, b)) => {
                let num = |s: &str| -> Option<u64> {
                    s.trim_start_matches(|c: char| c.is_ascii_alphabetic())
                        .parse()
                        .ok()
                };
                let (a, b) = (num(a)?, num(b.trim())?);
                b.checked_sub(a)? + 1
            }
            None => 1,
        };
    }
    Some((n, size))
}

/// The first `#imm` of `s` (decimal or `0x` hex, optionally negative).
fn imm(s: &str) -> Option<i64> {
    let t = s.split_once('#')?.1;
    let t = t
        .split(|c: char| c == ',' || c == ']' || c.is_whitespace())
        .next()?;
    let (neg, t) = match t.strip_prefix('-') {
        Some(t) => (true, t),
        None => (false, t),
    };
    let v = match t.strip_prefix("0x") {
        Some(h) => i64::from_str_radix(h, 16).ok()?,
        None => t.parse().ok()?,
    };
    Some(if neg { -v } else { v })
}

/// A branch or call target: the hex address before `<symbol>` (`bl 8000 <f>` or
/// `bl 0x8000 <f>`).
fn target(ops: &str) -> Option<u64> {
    let before = ops.split_once('<')?.0.trim();
    let hex = before.rsplit([' ', ',', '\t']).next()?;
    u64::from_str_radix(hex.trim_start_matches("0x"), 16).ok()
}

/// Per-function state while its instructions are read.
#[derive(Default)]
struct Scan {
    frame: u64,
    calls: BTreeSet<u64>,
    /// Branch targets (loops inside the body, or tail calls).
    jumps: BTreeSet<u64>,
    indirect: bool,
    /// Constants just built in registers (`movw`/`movt`/`mov #imm`).
    consts: BTreeMap<String, i64>,
    /// Registers holding `sp - N` (a realignment in progress): `N` plus slack.
    below_sp: BTreeMap<String, u64>,
}

impl Program {
    /// Parses `objdump -d --no-show-raw-insn` text; `address_taken` names the symbols whose
    /// address is taken ([`address_taken`]).
    pub fn parse(disassembly: &str, address_taken: &BTreeSet<String>) -> Result<Program> {
        let bad = |line: &str, msg: &str| Error::format("disassembly", format!("{msg}: `{line}`"));
        // Each function's scan, by start address (an alias's empty body is replaced by the
        // body that follows it).
        let mut scans: BTreeMap<u64, (String, Scan)> = BTreeMap::new();
        // Every symbol's address, aliases too (objdump prints each; the body follows the last).
        // A local name may stand for several functions: all count.
        let mut names: BTreeMap<String, Vec<u64>> = BTreeMap::new();
        let mut cur: Option<(String, u64, Scan)> = None;
        let mut finish = |cur: &mut Option<(String, u64, Scan)>| {
            if let Some((name, addr, scan)) = cur.take() {
                scans.insert(addr, (name, scan));
            }
        };
        for line in disassembly.lines() {
            // A symbol: `00000400 <Reset>:`.
            if let Some((addr, rest)) = line.split_once(" <") {
                if let (Ok(a), Some(name)) = (
                    u64::from_str_radix(addr.trim(), 16),
                    rest.strip_suffix(">:"),
                ) {
                    if !addr.starts_with(' ') {
                        names.entry(name.to_string()).or_default().push(a);
                        finish(&mut cur);
                        cur = Some((name.to_string(), a, Scan::default()));
                        continue;
                    }
                }
            }
            // An instruction (`--no-show-raw-insn`): `     400:\tmnemonic\toperands[\t; comment]`.
            let Some((addr, rest)) = line.split_once(':') else {
                continue;
            };
            if !addr.starts_with(' ') || u64::from_str_radix(addr.trim(), 16).is_err() {
                continue;
            }
            let Some((_, _, scan)) = cur.as_mut() else {
                continue;
            };
            let mut it = rest.split('\t').map(str::trim).filter(|f| !f.is_empty());
            let Some(m) = it.next() else { continue };
            let ops_full: String = it.collect::<Vec<_>>().join("\t");
            let ops = ops_full.split([';', '@']).next().unwrap_or("").trim();
            let m = m.to_ascii_lowercase();
            if m.starts_with('.') {
                continue;
            }
            let first = ops.split(',').next().unwrap_or("").trim();
            // A write to pc other than a return (`pop {.., pc}`, `ldm sp!, {.., pc}`,
            // `mov pc, lr`) jumps through a register.
            if first == "pc"
                && ops != "pc, lr"
                && base_of(&m, &["pop", "ldm", "ldmia", "ldmfd"]).is_none()
            {
                scan.indirect = true;
                continue;
            }
            // Calls and branches.
            if let Some(b) = base_of(&m, &["blx", "bl", "bx", "b", "cbz", "cbnz", "tbb", "tbh"]) {
                match b {
                    "bl" | "blx" | "b" | "cbz" | "cbnz" => match target(ops) {
                        Some(t) => {
                            // A call to its own start is recursion; a branch there is a loop.
                            if b == "bl" || b == "blx" {
                                scan.calls.insert(t);
                            } else {
                                scan.jumps.insert(t);
                            }
                        }
                        None if b == "blx" => scan.indirect = true,
                        None => return Err(bad(line, "a branch without a target")),
                    },
                    "bx" if first != "lr" => scan.indirect = true,
                    _ => {}
                }
                continue;
            }
            // Registers' constants, for `sub sp, rX`.
            if let Some(b) = base_of(&m, &["movw", "movt", "mov", "movs"]) {
                if first != "sp" {
                    match (b, imm(ops)) {
                        ("movt", Some(v)) => {
                            let lo = scan.consts.get(first).copied().unwrap_or(0) & 0xffff;
                            scan.consts
                                .insert(first.to_string(), ((v & 0xffff) << 16) | lo);
                        }
                        (_, Some(v)) => {
                            scan.consts.insert(first.to_string(), v);
                        }
                        _ => {
                            scan.consts.remove(first);
                            let src = ops.split(',').nth(1).map(str::trim);
                            match src.and_then(|s| scan.below_sp.get(s).copied()) {
                                Some(n) => scan.below_sp.insert(first.to_string(), n),
                                None => scan.below_sp.remove(first),
                            };
                        }
                    }
                    continue;
                }
            }
            // Stack-pointer decrements.
            let sp_dest = first == "sp" || first == "sp!";
            let store = m.starts_with("st") || m.starts_with("vst");
            // A store without writeback (`stmia sp, {..}`, `str r0, [sp, #4]`) writes memory,
            // not its registers; `stmia sp!` moves sp up.
            if store && !ops.contains('!') {
                // ... except a post-indexed store that moves sp down.
                if let Some(n) = ops
                    .split_once("[sp], #-")
                    .and_then(|(_, r)| imm(&format!("#{r}")))
                {
                    scan.frame = scan.frame.saturating_add(n.unsigned_abs());
                }
                continue;
            }
            let delta: Option<u64> = if let Some(b) = base_of(&m, &["push", "vpush"]) {
                let (n, size) = reg_list(ops).ok_or_else(|| bad(line, "a register list"))?;
                Some(n * if b == "vpush" { size } else { 4 })
            } else if let Some(b) = base_of(&m, &["stmdb", "stmfd", "vstmdb"]) {
                if first == "sp!" {
                    let (n, size) = reg_list(ops).ok_or_else(|| bad(line, "a register list"))?;
                    Some(n * if b == "vstmdb" { size } else { 4 })
                } else if first == "sp" {
                    return Err(bad(line, "a store-multiple at sp without writeback"));
                } else {
                    None
                }
            } else if store && first == "sp!" {
                None
            } else if ops.contains("[sp, #-") && ops.ends_with("]!") {
                let n = imm(ops.split_once("[sp").map(|(_, r)| r).unwrap_or(""))
                    .ok_or_else(|| bad(line, "an immediate"))?;
                Some(n.unsigned_abs())
            } else if base_of(&m, &["sub", "subw", "subs"]).is_some() {
                let parts: Vec<&str> = ops.split(',').map(str::trim).collect();
                let (dst, srcs) = (
                    parts.first().copied().unwrap_or(""),
                    &parts[1.min(parts.len())..],
                );
                let imm_or_reg = |s: &Scan, x: &str| -> Option<u64> {
                    if x.starts_with('#') {
                        imm(x).map(|v| v.unsigned_abs())
                    } else {
                        s.consts.get(x).map(|v| v.unsigned_abs())
                    }
                };
                match (dst, srcs) {
                    ("sp", [x]) | ("sp", ["sp", x]) => Some(
                        imm_or_reg(scan, x)
                            .ok_or_else(|| bad(line, "a stack adjustment by an unknown amount"))?,
                    ),
                    ("sp", [_, _]) => None, // sp = fp - N: an epilogue's restore
                    (r, ["sp", x]) => {
                        if let Some(n) = imm_or_reg(scan, x) {
                            scan.below_sp.insert(r.to_string(), n);
                        }
                        scan.consts.remove(r);
                        continue;
                    }
                    (r, _) => {
                        scan.consts.remove(r);
                        scan.below_sp.remove(r);
                        continue;
                    }
                }
            } else if base_of(&m, &["bfc", "bic", "bics"]).is_some() {
                // Realignment of a register holding sp - N: clearing the low k bits moves it
                // down by at most 2^k - 4 more (sp is word aligned).
                if let Some(n) = scan.below_sp.get(first).copied() {
                    let mask = if m.starts_with("bfc") {
                        let w = ops.split(',').nth(2).and_then(imm).unwrap_or(0);
                        (1i64 << w.clamp(0, 31)) - 1
                    } else {
                        ops.split(',').nth(2).and_then(imm).unwrap_or(0)
                    };
                    scan.below_sp.insert(
                        first.to_string(),
                        n + (mask.max(0) as u64).saturating_sub(3),
                    );
                }
                if sp_dest {
                    return Err(bad(line, "an unknown write to sp"));
                }
                continue;
            } else if sp_dest {
                match base_of(
                    &m,
                    &[
                        "mov", "add", "addw", "adds", "pop", "ldr", "ldm", "ldmia", "ldmfd",
                        "vpop", "vldmia",
                    ],
                ) {
                    Some("mov") => {
                        let src = ops.split(',').nth(1).map(str::trim).unwrap_or("");
                        scan.below_sp.get(src).copied()
                    }
                    Some(_) => None,
                    None => return Err(bad(line, "an unknown write to sp")),
                }
            } else {
                // Other instructions writing a register forget its constant.
                scan.consts.remove(first);
                scan.below_sp.remove(first);
                None
            };
            if let Some(d) = delta {
                scan.frame = scan
                    .frame
                    .checked_add(d)
                    .ok_or_else(|| bad(line, "a frame over u64"))?;
            }
        }
        finish(&mut cur);
        // Calls and tail calls reach the function that holds the target: a call even the
        // caller itself (recursion), a branch only when it leaves the caller's body.
        let starts: Vec<u64> = scans.keys().copied().collect();
        let holder = |t: u64| -> Option<u64> {
            let i = starts.partition_point(|&s| s <= t);
            (i > 0).then(|| starts[i - 1])
        };
        let functions: BTreeMap<u64, Function> = scans
            .into_iter()
            .map(|(addr, (name, scan))| {
                let jumps = scan
                    .jumps
                    .iter()
                    .filter_map(|&t| holder(t))
                    .filter(|&h| h != addr);
                let calls = scan
                    .calls
                    .iter()
                    .filter_map(|&t| holder(t))
                    .chain(jumps)
                    .collect();
                let f = Function {
                    name,
                    addr,
                    frame: scan.frame,
                    calls,
                    indirect: scan.indirect,
                };
                (addr, f)
            })
            .collect();
        let address_taken = address_taken
            .iter()
            .filter_map(|n| names.get(n))
            .flatten()
            .filter(|a| functions.contains_key(*a))
            .copied()
            .collect();
        Ok(Program {
            functions,
            address_taken,
        })
    }

    /// The program without the functions `drop` names: calls to them and their addresses
    /// are gone (e.g. the panic entry points, for the bound of a run that does not panic).
    pub fn excluding(&self, drop: impl Fn(&str) -> bool) -> Program {
        let gone: BTreeSet<u64> = self
            .functions
            .values()
            .filter(|f| drop(&f.name))
            .map(|f| f.addr)
            .collect();
        let functions = self
            .functions
            .iter()
            .filter(|(a, _)| !gone.contains(a))
            .map(|(&a, f)| {
                let mut f = f.clone();
                f.calls.retain(|c| !gone.contains(c));
                (a, f)
            })
            .collect();
        Program {
            functions,
            address_taken: self.address_taken.difference(&gone).copied().collect(),
        }
    }

    /// The function named `name` (exact symbol).
    pub fn find(&self, name: &str) -> Option<&Function> {
        self.functions.values().find(|f| f.name == name)
    }

    /// What `a` may call: its direct calls, and every address-taken function if it calls
    /// through a register.
    fn callees(&self, a: u64) -> Vec<u64> {
        let f = &self.functions[&a];
        let mut c: BTreeSet<u64> = f.calls.clone();
        if f.indirect {
            c.extend(self.address_taken.iter().copied());
        }
        c.into_iter()
            .filter(|t| self.functions.contains_key(t))
            .collect()
    }

    /// The stack bound of `root`: its frame plus the largest bound of its callees, over the
    /// call graph with indirect calls reaching every address-taken function; recursion
    /// bounded at `recursion` (module doc; 0: recursion is an error).
    pub fn bound(&self, root: &str, recursion: u64) -> Result<Bound> {
        let r = self
            .find(root)
            .ok_or_else(|| Error::invalid(format!("stack bound: no function `{root}`")))?;
        let graph: BTreeMap<u64, Vec<u64>> = self
            .functions
            .keys()
            .map(|&a| (a, self.callees(a)))
            .collect();
        let sccs = components(&graph, r.addr);
        // Bound and deepest exit per component, in Tarjan's order (callees first).
        let mut comp_of: BTreeMap<u64, usize> = BTreeMap::new();
        for (k, c) in sccs.iter().enumerate() {
            for &a in c {
                comp_of.insert(a, k);
            }
        }
        // Per component: (its bound, its own part, the callee of its deepest exit, cyclic).
        let mut best: Vec<(u64, u64, Option<u64>, bool)> = Vec::with_capacity(sccs.len());
        for (k, c) in sccs.iter().enumerate() {
            let cyclic = c.len() > 1 || graph[&c[0]].contains(&c[0]);
            let mut exit: Option<(u64, u64)> = None;
            for &a in c {
                for &t in &graph[&a] {
                    let kt = comp_of[&t];
                    if kt != k {
                        let b = best[kt].0;
                        if exit.is_none_or(|(eb, et)| {
                            (b, std::cmp::Reverse(t)) > (eb, std::cmp::Reverse(et))
                        }) {
                            exit = Some((b, t));
                        }
                    }
                }
            }
            let frames = c
                .iter()
                .try_fold(0u64, |s, a| s.checked_add(self.functions[a].frame));
            let own = if cyclic {
                if recursion == 0 {
                    let names: Vec<&str> =
                        c.iter().map(|a| self.functions[a].name.as_str()).collect();
                    return Err(Error::invalid(format!(
                        "stack bound: recursion (no static bound) among {}",
                        names.join(", ")
                    )));
                }
                frames.and_then(|f| f.checked_mul(recursion))
            } else {
                frames
            };
            let over = || Error::invalid("stack bound: over u64");
            let own = own.ok_or_else(over)?;
            let bytes = own.checked_add(exit.map_or(0, |e| e.0)).ok_or_else(over)?;
            best.push((bytes, own, exit.map(|e| e.1), cyclic));
        }
        // The deepest path: a component stands as one entry.
        let mut path = Vec::new();
        let mut at = Some(r.addr);
        while let Some(a) = at {
            let k = comp_of[&a];
            let (_, own, exit, cyclic) = best[k];
            let f = &self.functions[&a];
            let name = if cyclic {
                format!(
                    "recursion among {} functions from {} (each at most {recursion} deep)",
                    sccs[k].len(),
                    f.name
                )
            } else {
                f.name.clone()
            };
            path.push((name, own));
            at = exit;
        }
        Ok(Bound {
            bytes: best[comp_of[&r.addr]].0,
            path,
        })
    }

    /// The bound of a firmware: thread root `main` plus each of `exceptions` (the handlers
    /// that may preempt it, each with the hardware's exception frame) that exists.
    pub fn firmware_bound(
        &self,
        main: &str,
        exceptions: &[&str],
        recursion: u64,
    ) -> Result<FirmwareBound> {
        let m = self.bound(main, recursion)?;
        let mut bytes = m.bytes;
        let mut ex = Vec::new();
        for &e in exceptions {
            if self.find(e).is_some() {
                let b = self.bound(e, recursion)?;
                bytes += b.bytes + EXCEPTION_FRAME_FP;
                ex.push((e.to_string(), b));
            }
        }
        Ok(FirmwareBound {
            main: m,
            exceptions: ex,
            bytes,
            functions: (self.functions.len(), self.address_taken.len()),
        })
    }
}

/// The strongly connected components of the call graph reachable from `root`, callees
/// before callers (Tarjan's algorithm, iterative: a deep graph cannot overflow the
/// host's stack).
fn components(graph: &BTreeMap<u64, Vec<u64>>, root: u64) -> Vec<Vec<u64>> {
    let mut index: BTreeMap<u64, (usize, usize)> = BTreeMap::new(); // (index, lowlink)
    let mut on_stack: BTreeSet<u64> = BTreeSet::new();
    let mut stack: Vec<u64> = Vec::new();
    let mut out = Vec::new();
    let mut work: Vec<(u64, &[u64], usize)> = Vec::new();
    let mut next = 0usize;
    let mut enter = |a: u64,
                     index: &mut BTreeMap<u64, (usize, usize)>,
                     stack: &mut Vec<u64>,
                     on_stack: &mut BTreeSet<u64>| {
        index.insert(a, (next, next));
        next += 1;
        stack.push(a);
        on_stack.insert(a);
    };
    enter(root, &mut index, &mut stack, &mut on_stack);
    work.push((root, &graph[&root], 0));
    while let Some((a, cs, i)) = work.last_mut() {
        let a = *a;
        if let Some(&c) = cs.get(*i) {
            *i += 1;
            match index.get(&c) {
                None => {
                    enter(c, &mut index, &mut stack, &mut on_stack);
                    let cc = &graph[&c];
                    work.push((c, cc, 0));
                }
                Some(&(ci, _)) if on_stack.contains(&c) => {
                    let e = index.get_mut(&a).expect("visited");
                    e.1 = e.1.min(ci);
                }
                Some(_) => {}
            }
            continue;
        }
        work.pop();
        let (ai, al) = index[&a];
        if let Some((p, _, _)) = work.last() {
            let pl = index[p].1;
            index.get_mut(p).expect("visited").1 = pl.min(al);
        }
        if ai == al {
            let mut comp = Vec::new();
            while let Some(x) = stack.pop() {
                on_stack.remove(&x);
                comp.push(x);
                if x == a {
                    break;
                }
            }
            comp.sort_unstable();
            out.push(comp);
        }
    }
    out
}

/// A readable form of a symbol: Rust's legacy mangling (`_ZN` length-prefixed parts, the
/// hash dropped) as `a::b::c`; other symbols as they are.
pub fn short_name(sym: &str) -> String {
    let Some(mut rest) = sym.strip_prefix("_ZN") else {
        return sym.to_string();
    };
    let mut parts = Vec::new();
    while let Some(d) = rest.find(|c: char| !c.is_ascii_digit()).filter(|&d| d > 0) {
        let Ok(n) = rest[..d].parse::<usize>() else {
            break;
        };
        let Some(part) = rest.get(d..d + n) else {
            break;
        };
        rest = &rest[d + n..];
        if part.len() == 17
            && part.starts_with('h')
            && part[1..].chars().all(|c| c.is_ascii_hexdigit())
        {
            break;
        }
        // A part that starts with `$` is escaped with a leading `_`.
        let part = part
            .strip_prefix('_')
            .filter(|p| p.starts_with('$'))
            .unwrap_or(part);
        let part = part
            .replace("$LT$", "<")
            .replace("$GT$", ">")
            .replace("$u20$", " ")
            .replace("$RF$", "&")
            .replace("$C$", ",")
            .replace("..", "::");
        parts.push(part);
    }
    if parts.is_empty() {
        sym.to_string()
    } else {
        parts.join("::")
    }
}

/// Relocation types that branch to a symbol rather than take its address.
const BRANCH_RELOCS: [&str; 9] = [
    "R_ARM_THM_CALL",
    "R_ARM_THM_JUMP24",
    "R_ARM_THM_JUMP19",
    "R_ARM_THM_JUMP11",
    "R_ARM_THM_JUMP8",
    "R_ARM_THM_JUMP6",
    "R_ARM_CALL",
    "R_ARM_JUMP24",
    "R_ARM_NONE",
];

/// The symbols whose address is taken, from `objdump -r` of an ELF linked with
/// `--emit-relocs`: every symbol a relocation other than a branch names, in a section that is
/// neither the vector table (the exception roots) nor debug or unwind information.
pub fn address_taken(relocations: &str) -> BTreeSet<String> {
    let mut taken = BTreeSet::new();
    let mut counted = false;
    for line in relocations.lines() {
        if let Some(sec) = line
            .strip_prefix("RELOCATION RECORDS FOR [")
            .and_then(|r| r.strip_suffix("]:"))
        {
            counted = !(sec == ".vector_table"
                || sec.starts_with(".debug")
                || sec.starts_with(".ARM.ex")
                || sec == ".comment");
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if counted
            && f.len() >= 3
            && u64::from_str_radix(f[0], 16).is_ok()
            && f[1].starts_with("R_")
            && !BRANCH_RELOCS.contains(&f[1])
        {
            // `symbol` or `symbol+0x1` (the Thumb bit).
            let sym = f[2].split('+').next().unwrap_or(f[2]);
            taken.insert(sym.to_string());
        }
    }
    taken
}

/// Runs `objdump` (e.g. `arm-none-eabi-objdump`) on `elf` (linked with `--emit-relocs`): its
/// disassembly and its relocations, parsed.
pub fn program_of_elf(objdump: &str, elf: &Path) -> Result<Program> {
    let run = |args: &[&str]| -> Result<String> {
        let out = std::process::Command::new(objdump)
            .args(args)
            .arg(elf)
            .output()
            .map_err(|e| Error::invalid(format!("running {objdump}: {e}")))?;
        if !out.status.success() {
            return Err(Error::invalid(format!(
                "{objdump} {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            )));
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    };
    let relocs = run(&["-r"])?;
    if !relocs.contains("RELOCATION RECORDS FOR [.text]") {
        return Err(Error::invalid(format!(
            "{}: no relocations of .text (link with --emit-relocs): the indirect calls' targets \
             are unknown",
            elf.display()
        )));
    }
    Program::parse(
        &run(&["-d", "--no-show-raw-insn"])?,
        &address_taken(&relocs),
    )
}
#[cfg(test)]
mod tests {
    use super::*;

    /// `objdump -d --no-show-raw-insn` text from `(symbol, address, [instruction])`.
    fn disasm(funcs: &[(&str, u64, &[&str])]) -> String {
        let mut s = String::from("\nDisassembly of section .text:\n");
        for (name, addr, insns) in funcs {
            s += &format!("\n{addr:08x} <{name}>:\n");
            for (k, i) in insns.iter().enumerate() {
                s += &format!(
                    "{:8x}:\t{}\n",
                    addr + 4 * k as u64,
                    i.replacen(' ', "\t", 1)
                );
            }
        }
        s
    }

    fn none() -> BTreeSet<String> {
        BTreeSet::new()
    }

    #[test]
    fn frames_sum_the_decrements_and_calls_add_the_deepest_callee() {
        let d = disasm(&[
            (
                "main",
                0x8000,
                &[
                    "push {r4, r5, r6, r7, lr}",
                    "add r7, sp, #12",
                    "sub sp, #16",
                    "cmp r0, #0",
                    "beq.n 8014 <main+0x14>",
                    "bl 8100 <f>",
                    "bl 8200 <g>",
                    "add sp, #16",
                    "pop {r4, r5, r6, r7, pc}",
                ],
            ),
            (
                "f",
                0x8100,
                &[
                    "push {r7, lr}",
                    "vpush {d8-d9}",
                    "sub.w sp, sp, #1024",
                    "str.w r8, [sp, #-4]!",
                    "stmia.w sp, {r0, r9, fp}",
                    "str r0, [sp, #8]",
                    "add.w sp, sp, #1024",
                    "vpop {d8-d9}",
                    "pop {r7, pc}",
                ],
            ),
            ("g", 0x8200, &["push {r7, lr}", "b.w 8300 <h>"]),
            (
                "h",
                0x8300,
                &["strd r4, r5, [sp, #-8]!", "str r6, [sp], #-4", "bx lr"],
            ),
        ]);
        let p = Program::parse(&d, &none()).unwrap();
        assert_eq!(p.find("main").unwrap().frame, 20 + 16);
        // push 8, vpush of 2 d-registers 16, sub 1024, pre-indexed store 4; the stores
        // without writeback move nothing.
        assert_eq!(p.find("f").unwrap().frame, 8 + 16 + 1024 + 4);
        // main's branch into its own body is not a call; g's tail call is.
        assert_eq!(
            p.find("main").unwrap().calls,
            BTreeSet::from([0x8100, 0x8200])
        );
        assert_eq!(p.find("g").unwrap().calls, BTreeSet::from([0x8300]));
        let b = p.bound("main", 0).unwrap();
        assert_eq!(b.bytes, 36 + 1052);
        assert_eq!(
            b.path,
            vec![("main".to_string(), 36), ("f".to_string(), 1052)]
        );
        assert_eq!(p.bound("g", 0).unwrap().bytes, 8 + 8 + 4);
    }

    #[test]
    fn an_indirect_call_reaches_every_address_taken_function_and_no_other() {
        let d = disasm(&[
            ("main", 0x8000, &["push {r7, lr}", "blx r3", "pop {r7, pc}"]),
            ("taken", 0x8100, &["sub sp, #200", "add sp, #200", "bx lr"]),
            (
                "also_taken",
                0x8200,
                &["sub sp, #100", "add sp, #100", "bx lr"],
            ),
            (
                "not_taken",
                0x8300,
                &["sub sp, #4000", "add sp, #4000", "bx lr"],
            ),
        ]);
        let relocs =
            "\nRELOCATION RECORDS FOR [.vector_table]:\nOFFSET   TYPE              VALUE\n\
                      00000004 R_ARM_ABS32       not_taken\n\n\
                      RELOCATION RECORDS FOR [.text]:\nOFFSET   TYPE              VALUE\n\
                      0000007a R_ARM_THM_CALL    not_taken\n\
                      000000ac R_ARM_THM_MOVW_ABS_NC  also_taken\n\
                      000000b0 R_ARM_THM_MOVT_ABS  also_taken\n\n\
                      RELOCATION RECORDS FOR [.rodata]:\nOFFSET   TYPE              VALUE\n\
                      0000000c R_ARM_ABS32       taken+0x1\n\n\
                      RELOCATION RECORDS FOR [.debug_info]:\nOFFSET   TYPE              VALUE\n\
                      0000000c R_ARM_ABS32       not_taken\n";
        let taken = address_taken(relocs);
        // A call, the vector table and debug information take no address.
        assert_eq!(
            taken,
            BTreeSet::from(["also_taken".to_string(), "taken".to_string()])
        );
        let p = Program::parse(&d, &taken).unwrap();
        assert_eq!(p.address_taken, BTreeSet::from([0x8100, 0x8200]));
        // A relocation may name an alias of the symbol objdump shows the body under.
        let aliased = d.replace(
            "\n00008100 <taken>:",
            "\n00008100 <taken>:\n00008100 <alias>:",
        );
        let q = Program::parse(&aliased, &BTreeSet::from(["taken".to_string()])).unwrap();
        assert_eq!(q.address_taken, BTreeSet::from([0x8100]));
        assert_eq!(q.find("alias").unwrap().frame, 200);
        let twice = d.replace("<also_taken>:", "<taken>:");
        let q = Program::parse(&twice, &BTreeSet::from(["taken".to_string()])).unwrap();
        assert_eq!(q.address_taken, BTreeSet::from([0x8100, 0x8200]));
        let b = p.bound("main", 0).unwrap();
        assert_eq!(b.bytes, 8 + 200);
        assert_eq!(b.path[1].0, "taken");
        let all = BTreeSet::from(["taken", "also_taken", "not_taken"].map(String::from));
        let p = Program::parse(&d, &all).unwrap();
        assert_eq!(p.bound("main", 0).unwrap().bytes, 8 + 4000);
        // An indirect jump (not a return) counts as a call through a register.
        for ind in ["bx r2", "mov pc, r1", "ldr pc, [r0, #4]"] {
            let d = disasm(&[("m", 0x8000, &["push {r7, lr}", ind])]);
            assert!(
                Program::parse(&d, &none())
                    .unwrap()
                    .find("m")
                    .unwrap()
                    .indirect,
                "{ind}"
            );
        }
        for ret in [
            "bx lr",
            "pop {r7, pc}",
            "ldmia.w sp!, {r4, pc}",
            "mov pc, lr",
        ] {
            let d = disasm(&[("m", 0x8000, &["push {r7, lr}", ret])]);
            assert!(
                !Program::parse(&d, &none())
                    .unwrap()
                    .find("m")
                    .unwrap()
                    .indirect,
                "{ret}"
            );
        }
    }

    #[test]
    fn recursion_is_refused_by_name_or_bounded_at_the_given_depth() {
        let d = disasm(&[
            (
                "main",
                0x8000,
                &["push {r7, lr}", "bl 8100 <f>", "pop {r7, pc}"],
            ),
            (
                "f",
                0x8100,
                &["push {r7, lr}", "bl 8200 <g>", "pop {r7, pc}"],
            ),
            (
                "g",
                0x8200,
                &["push {r7, lr}", "bl 8100 <f>", "pop {r7, pc}"],
            ),
        ]);
        let p = Program::parse(&d, &none()).unwrap();
        let e = p.bound("main", 0).unwrap_err().to_string();
        assert!(e.contains("recursion (no static bound) among f, g"), "{e}");
        // Each of f and g at most 3 times on the stack: 3 x (8 + 8) under main's 8.
        let b = p.bound("main", 3).unwrap();
        assert_eq!(b.bytes, 8 + 3 * 16);
        assert_eq!(b.path.len(), 2);
        assert!(
            b.path[1].0.starts_with("recursion among 2 functions"),
            "{:?}",
            b.path
        );
        assert_eq!(b.path[1].1, 48);
        // A function calling itself is recursion too; a branch to its own start a loop.
        let d = disasm(&[
            (
                "main",
                0x8000,
                &["push {r7, lr}", "bl 8100 <f>", "b.n 8000 <main>"],
            ),
            (
                "f",
                0x8100,
                &["push {r4, lr}", "bl 8100 <f>", "pop {r4, pc}"],
            ),
        ]);
        let p = Program::parse(&d, &none()).unwrap();
        assert!(p.bound("f", 0).is_err());
        assert_eq!(p.bound("main", 2).unwrap().bytes, 8 + 2 * 8);
        assert!(Program::parse(&disasm(&[]), &none())
            .unwrap()
            .bound("main", 0)
            .is_err());
    }

    #[test]
    fn unknown_stack_writes_are_refused() {
        for bad in ["eor sp, sp, r1", "sub sp, r6", "ldr sp, [r0]x"] {
            let d = disasm(&[("main", 0x8000, &["push {r7, lr}", bad, "pop {r7, pc}"])]);
            match Program::parse(&d, &none()) {
                Err(e) => assert!(
                    e.to_string().contains(bad.split(' ').next().unwrap()),
                    "{bad}: {e}"
                ),
                Ok(_) if bad.starts_with("ldr") => {} // a load into sp is a restore
                Ok(p) => panic!("{bad} accepted: frame {}", p.find("main").unwrap().frame),
            }
        }
    }

    #[test]
    fn constants_and_realignment_size_dynamic_looking_adjustments() {
        let d = disasm(&[
            (
                "big",
                0x8000,
                &[
                    "push {r4, r6, r7, lr}",
                    "movw r6, #4104",
                    "sub sp, r6",
                    "bx lr",
                ],
            ),
            (
                "aligned",
                0x8100,
                &[
                    "push {r4, r7, lr}",
                    "sub.w r4, sp, #40",
                    "bfc r4, #0, #4",
                    "mov sp, r4",
                    "mov sp, r7",
                    "pop {r4, r7, pc}",
                ],
            ),
        ]);
        let p = Program::parse(&d, &none()).unwrap();
        assert_eq!(p.find("big").unwrap().frame, 16 + 4104);
        // 12 pushed, 40 below sp, then up to 12 more to a 16-byte boundary from a word one.
        assert_eq!(p.find("aligned").unwrap().frame, 12 + 40 + 12);
    }

    #[test]
    fn excluding_a_function_drops_its_calls_and_its_address() {
        let d = disasm(&[
            (
                "main",
                0x8000,
                &["push {r7, lr}", "bl 8100 <panic>", "blx r1", "bl 8300 <f>"],
            ),
            ("panic", 0x8100, &["sub sp, #1000", "b.n 8100 <panic>"]),
            ("fmt", 0x8200, &["sub sp, #500", "bx lr"]),
            ("f", 0x8300, &["sub sp, #12", "bx lr"]),
        ]);
        let taken = BTreeSet::from(["fmt".to_string()]);
        let p = Program::parse(&d, &taken).unwrap();
        assert_eq!(p.bound("main", 0).unwrap().bytes, 8 + 1000);
        let q = p.excluding(|n| n == "panic");
        assert_eq!(q.bound("main", 0).unwrap().bytes, 8 + 500);
        let q = q.excluding(|n| n == "fmt");
        assert_eq!(q.bound("main", 0).unwrap().bytes, 8 + 12);
        assert!(q.address_taken.is_empty() && q.find("panic").is_none());
    }

    #[test]
    fn legacy_symbols_read_as_paths() {
        assert_eq!(
            short_name("_ZN12quadbev_core6decode3det13decode_groups17h6cd14de294fb4c36E"),
            "quadbev_core::decode::det::decode_groups"
        );
        assert_eq!(
            short_name("_ZN44_$LT$$RF$T$u20$as$u20$core..fmt..Display$GT$3fmt17h69dfc6d019af42cfE"),
            "<&T as core::fmt::Display>::fmt"
        );
        for raw in ["Reset", "_RNvNtCs7ldSeZOOJos_4core3fmt5write", "_ZN3"] {
            assert_eq!(short_name(raw), raw);
        }
    }

    #[test]
    fn firmware_bound_adds_each_handler_and_its_exception_frame() {
        let d = disasm(&[
            (
                "Reset",
                0x8000,
                &["push {r7, lr}", "sub sp, #8", "b.n 8000 <Reset>"],
            ),
            ("SysTick", 0x8100, &["push {r7, lr}", "pop {r7, pc}"]),
        ]);
        let p = Program::parse(&d, &none()).unwrap();
        let b = p
            .firmware_bound("Reset", &["SysTick", "HardFault"], 0)
            .unwrap();
        assert_eq!(b.exceptions.len(), 1, "an absent handler is skipped");
        assert_eq!(b.bytes, 16 + 8 + EXCEPTION_FRAME_FP);
        assert_eq!(EXCEPTION_FRAME_FP, 108);
    }
}
