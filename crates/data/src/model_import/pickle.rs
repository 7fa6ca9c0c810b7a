//! A minimal pickle VM: the opcodes `torch.save` emits (protocol 2, and the few protocol 4
//! framing opcodes), building plain values. Nothing is imported or called: `GLOBAL` gives a
//! name, `REDUCE` a [`Value::Call`] for the caller to interpret, except
//! `collections.OrderedDict()`, which becomes a dict. Any other opcode is an error naming
//! it and its offset.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

/// A decoded pickle value. Dicts and lists are shared (as in Python), so a dict filled
/// after it was memoized is the same dict when fetched from the memo.
#[derive(Clone, Debug)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Rc<RefCell<Vec<Value>>>),
    /// Key/value pairs in insertion order (a later SETITEM of an equal key replaces).
    Dict(Rc<RefCell<Vec<(Value, Value)>>>),
    /// `module.name`, as GLOBAL / STACK_GLOBAL push it.
    Global {
        module: String,
        name: String,
    },
    /// A persistent id (BINPERSID), unresolved: torch's storage references.
    Persistent(Box<Value>),
    /// `module.name(*args)` (REDUCE), not evaluated.
    Call {
        module: String,
        name: String,
        args: Vec<Value>,
    },
}

impl Value {
    /// A short description for messages: the kind of value.
    pub fn kind(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "a bool".into(),
            Value::Int(_) => "an int".into(),
            Value::Float(_) => "a float".into(),
            Value::Str(_) => "a string".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Tuple(_) => "a tuple".into(),
            Value::List(_) => "a list".into(),
            Value::Dict(_) => "a dict".into(),
            Value::Global { module, name } => format!("the name {module}.{name}"),
            Value::Persistent(_) => "a persistent id".into(),
            Value::Call { module, name, .. } => format!("a call of {module}.{name}"),
        }
    }

    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    fn same_key(&self, other: &Value) -> bool {
        match (self, other) {
            (Value::Str(a), Value::Str(b)) => a == b,
            (Value::Int(a), Value::Int(b)) => a == b,
            _ => false,
        }
    }
}

/// A pickle the VM cannot run: what, at which byte of the stream.
#[derive(Debug, Clone, PartialEq)]
pub struct PickleError {
    pub offset: usize,
    pub message: String,
}

impl std::fmt::Display for PickleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "at byte {}: {}", self.offset, self.message)
    }
}

/// The name of every pickle opcode (protocols 0–5), for messages.
fn opcode_name(op: u8) -> Option<&'static str> {
    Some(match op {
        b'(' => "MARK",
        b'.' => "STOP",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'L' => "LONG",
        b'M' => "BININT2",
        b'N' => "NONE",
        b'P' => "PERSID",
        b'Q' => "BINPERSID",
        b'R' => "REDUCE",
        b'S' => "STRING",
        b'T' => "BINSTRING",
        b'U' => "SHORT_BINSTRING",
        b'V' => "UNICODE",
        b'X' => "BINUNICODE",
        b'a' => "APPEND",
        b'b' => "BUILD",
        b'c' => "GLOBAL",
        b'd' => "DICT",
        b'}' => "EMPTY_DICT",
        b'e' => "APPENDS",
        b'g' => "GET",
        b'h' => "BINGET",
        b'i' => "INST",
        b'j' => "LONG_BINGET",
        b'l' => "LIST",
        b']' => "EMPTY_LIST",
        b'o' => "OBJ",
        b'p' => "PUT",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        b's' => "SETITEM",
        b't' => "TUPLE",
        b')' => "EMPTY_TUPLE",
        b'u' => "SETITEMS",
        b'G' => "BINFLOAT",
        0x80 => "PROTO",
        0x81 => "NEWOBJ",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        0x8a => "LONG1",
        0x8b => "LONG4",
        b'B' => "BINBYTES",
        b'C' => "SHORT_BINBYTES",
        0x8c => "SHORT_BINUNICODE",
        0x8d => "BINUNICODE8",
        0x8e => "BINBYTES8",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x93 => "STACK_GLOBAL",
        0x94 => "MEMOIZE",
        0x95 => "FRAME",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => return None,
    })
}

/// Stack entries: values and MARKs.
enum Slot {
    Mark,
    Value(Value),
}

struct Vm<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Offset of the opcode being run, for messages.
    op_at: usize,
    stack: Vec<Slot>,
    memo: HashMap<u32, Value>,
}

impl<'a> Vm<'a> {
    fn fail<T>(&self, message: impl Into<String>) -> Result<T, PickleError> {
        Err(PickleError {
            offset: self.op_at,
            message: message.into(),
        })
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        match self.pos.checked_add(n).filter(|&e| e <= self.bytes.len()) {
            Some(end) => {
                let s = &self.bytes[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => self.fail(format!(
                "the argument of {} runs past the end of the pickle ({} bytes)",
                opcode_name(self.bytes[self.op_at]).unwrap_or("?"),
                self.bytes.len()
            )),
        }
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, PickleError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap()))
    }
    fn u32(&mut self) -> Result<u32, PickleError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64, PickleError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }

    fn len_arg(&mut self, n: u64) -> Result<usize, PickleError> {
        match usize::try_from(n) {
            Ok(n) => Ok(n),
            Err(_) => self.fail(format!("a length of {n} bytes")),
        }
    }

    fn line(&mut self) -> Result<&'a str, PickleError> {
        let rest = &self.bytes[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return self.fail("a GLOBAL name without its newline");
        };
        self.pos += n + 1;
        match std::str::from_utf8(&rest[..n]) {
            Ok(s) => Ok(s),
            Err(_) => self.fail("a GLOBAL name that is not UTF-8"),
        }
    }

    fn utf8(&self, b: &[u8]) -> Result<String, PickleError> {
        match std::str::from_utf8(b) {
            Ok(s) => Ok(s.to_string()),
            Err(_) => self.fail("a string that is not UTF-8"),
        }
    }

    fn push(&mut self, v: Value) {
        self.stack.push(Slot::Value(v));
    }

    fn pop(&mut self) -> Result<Value, PickleError> {
        match self.stack.pop() {
            Some(Slot::Value(v)) => Ok(v),
            Some(Slot::Mark) => self.fail("expected a value on the stack, found a MARK"),
            None => self.fail("the stack is empty"),
        }
    }

    fn top(&mut self) -> Result<&mut Value, PickleError> {
        match self.stack.last_mut() {
            Some(Slot::Value(v)) => Ok(v),
            _ => Err(PickleError {
                offset: self.op_at,
                message: "expected a value on top of the stack".into(),
            }),
        }
    }

    /// The values above the topmost MARK, which is removed.
    fn pop_mark(&mut self) -> Result<Vec<Value>, PickleError> {
        let Some(m) = self.stack.iter().rposition(|s| matches!(s, Slot::Mark)) else {
            return self.fail("no MARK on the stack");
        };
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items
            .into_iter()
            .map(|s| match s {
                Slot::Value(v) => v,
                Slot::Mark => unreachable!("the topmost MARK"),
            })
            .collect())
    }

    fn memo_get(&self, i: u32) -> Result<Value, PickleError> {
        match self.memo.get(&i) {
            Some(v) => Ok(v.clone()),
            None => self.fail(format!("memo entry {i} was never stored")),
        }
    }

    fn memo_put(&mut self, i: u32) -> Result<(), PickleError> {
        let v = self.top()?.clone();
        self.memo.insert(i, v);
        Ok(())
    }

    fn set_items(&mut self, pairs: Vec<Value>) -> Result<(), PickleError> {
        if !pairs.len().is_multiple_of(2) {
            return self.fail("SETITEMS with an odd number of values");
        }
        let Value::Dict(d) = self.top()?.clone() else {
            let kind = self.top()?.kind();
            return self.fail(format!("setting items of {kind}, not a dict"));
        };
        let mut d = d.borrow_mut();
        let mut it = pairs.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            match d.iter_mut().find(|(old, _)| old.same_key(&k)) {
                Some(slot) => slot.1 = v,
                None => d.push((k, v)),
            }
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<(), PickleError> {
        let Value::List(l) = self.top()?.clone() else {
            let kind = self.top()?.kind();
            return self.fail(format!("appending to {kind}, not a list"));
        };
        l.borrow_mut().extend(items);
        Ok(())
    }

    fn run(&mut self) -> Result<Value, PickleError> {
        loop {
            self.op_at = self.pos;
            let Some(&op) = self.bytes.get(self.pos) else {
                return self.fail("the pickle ends without STOP (truncated)");
            };
            self.pos += 1;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return self
                            .fail(format!("pickle protocol {p} (this reader knows 2 to 5)"));
                    }
                }
                0x95 => {
                    self.u64()?; // FRAME: a length hint only
                }
                b'.' => {
                    let v = self.pop()?;
                    if !self.stack.is_empty() {
                        return self.fail("STOP with values left on the stack");
                    }
                    return Ok(v);
                }
                b'(' => self.stack.push(Slot::Mark),
                b'N' => self.push(Value::None),
                0x88 => self.push(Value::Bool(true)),
                0x89 => self.push(Value::Bool(false)),
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(Value::Int(i64::from(v)));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(i64::from(v)));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Value::Int(i64::from(v)));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    if n > 8 {
                        return self.fail(format!("an integer of {n} bytes (at most 8 are read)"));
                    }
                    let b = self.take(n)?;
                    let mut v: i64 = 0;
                    for (i, &x) in b.iter().enumerate() {
                        v |= i64::from(x) << (8 * i);
                    }
                    if (1..8).contains(&n) && b[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n); // two's complement sign
                    }
                    self.push(Value::Int(v));
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().unwrap());
                    self.push(Value::Float(v));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => u64::from(self.u32()?),
                        0x8c => u64::from(self.u8()?),
                        _ => self.u64()?,
                    };
                    let n = self.len_arg(n)?;
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s));
                }
                b'C' | b'B' | 0x8e => {
                    let n = match op {
                        b'C' => u64::from(self.u8()?),
                        b'B' => u64::from(self.u32()?),
                        _ => self.u64()?,
                    };
                    let n = self.len_arg(n)?;
                    let b = self.take(n)?.to_vec();
                    self.push(Value::Bytes(b));
                }
                b')' => self.push(Value::Tuple(Vec::new())),
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Value::Tuple(items));
                }
                b']' => self.push(Value::List(Rc::default())),
                b'a' => {
                    let v = self.pop()?;
                    self.append(vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b'}' => self.push(Value::Dict(Rc::default())),
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    self.set_items(items)?;
                }
                b'q' => {
                    let i = self.u8()?;
                    self.memo_put(u32::from(i))?;
                }
                b'r' => {
                    let i = self.u32()?;
                    self.memo_put(i)?;
                }
                0x94 => {
                    let i = self.memo.len() as u32;
                    self.memo_put(i)?;
                }
                b'h' => {
                    let i = self.u8()?;
                    let v = self.memo_get(u32::from(i))?;
                    self.push(v);
                }
                b'j' => {
                    let i = self.u32()?;
                    let v = self.memo_get(i)?;
                    self.push(v);
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.push(Value::Global { module, name });
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return self.fail("STACK_GLOBAL of values that are not strings");
                    };
                    self.push(Value::Global { module, name });
                }
                b'Q' => {
                    let pid = self.pop()?;
                    self.push(Value::Persistent(Box::new(pid)));
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let Value::Tuple(args) = args else {
                        return self.fail(format!("REDUCE with {} as arguments", args.kind()));
                    };
                    let Value::Global { module, name } = callable else {
                        return self.fail(format!("REDUCE of {}, not a name", callable.kind()));
                    };
                    if (module.as_str(), name.as_str()) == ("collections", "OrderedDict") {
                        if !args.is_empty() {
                            return self.fail("collections.OrderedDict called with arguments");
                        }
                        self.push(Value::Dict(Rc::default()));
                    } else {
                        self.push(Value::Call { module, name, args });
                    }
                }
                b'b' => {
                    // BUILD: torch sets an OrderedDict's attributes (its `_metadata`, the
                    // modules' versions); nothing of it is a tensor, so it is dropped.
                    let _state = self.pop()?;
                    if !matches!(self.top()?, Value::Dict(_)) {
                        let kind = self.top()?.kind();
                        return self.fail(format!("BUILD of {kind} (only a dict's state is read)"));
                    }
                }
                b'0' => {
                    self.pop()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.push(v);
                }
                b'1' => {
                    self.pop_mark()?;
                }
                _ => {
                    return self.fail(match opcode_name(op) {
                        Some(n) => {
                            format!("opcode {n} ({op:#04x}), which this reader does not run")
                        }
                        None => format!("unknown opcode {op:#04x}"),
                    });
                }
            }
        }
    }
}

/// Runs the pickle in `bytes` to its STOP and returns the value it built.
pub fn load(bytes: &[u8]) -> Result<Value, PickleError> {
    let mut vm = Vm {
        bytes,
        pos: 0,
        op_at: 0,
        stack: Vec::new(),
        memo: HashMap::new(),
    };
    let v = vm.run()?;
    if vm.pos != bytes.len() {
        return Err(PickleError {
            offset: vm.pos,
            message: format!("{} bytes after STOP", bytes.len() - vm.pos),
        });
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pickle.dumps(OrderedDict([('a', 1), ('b', (True, None, -2, 300))]), 2)`, by hand.
    fn ordered_dict() -> Vec<u8> {
        let mut p = vec![0x80, 2];
        p.extend(b"ccollections\nOrderedDict\nq\x00)Rq\x01(");
        p.extend(b"X\x01\x00\x00\x00aq\x02K\x01");
        p.extend(b"X\x01\x00\x00\x00bq\x03(\x88NJ");
        p.extend((-2i32).to_le_bytes());
        p.push(b'M');
        p.extend(300u16.to_le_bytes());
        p.extend(b"tq\x04u.");
        p
    }

    #[test]
    fn an_ordered_dict_with_a_tuple() {
        let v = load(&ordered_dict()).unwrap();
        let Value::Dict(d) = v else { panic!("{v:?}") };
        let d = d.borrow();
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].0.as_str(), Some("a"));
        assert_eq!(d[0].1.as_int(), Some(1));
        let Value::Tuple(t) = &d[1].1 else { panic!() };
        assert!(matches!(
            t[..],
            [
                Value::Bool(true),
                Value::None,
                Value::Int(-2),
                Value::Int(300)
            ]
        ));
    }

    #[test]
    fn memo_shares_a_dict_filled_later() {
        // (MARK, d = {} memoized as 0, d['k'] = [1], memo[0], TUPLE): (d, d), one dict.
        let e = load(b"\x80\x02}K\x01.").unwrap_err();
        assert!(e.message.contains("left on the stack"), "{e}");
        let p = b"\x80\x02(}q\x00X\x01\x00\x00\x00k]q\x01K\x01ash\x00t.".to_vec();
        let Value::Tuple(t) = load(&p).unwrap() else {
            panic!()
        };
        let (Value::Dict(a), Value::Dict(b)) = (&t[0], &t[1]) else {
            panic!()
        };
        assert!(Rc::ptr_eq(a, b));
        assert_eq!(b.borrow().len(), 1);
    }

    #[test]
    fn persistent_ids_reduce_and_long1() {
        // torch's tensor record: _rebuild_tensor_v2((storage pid), 0, (2,), (1,), False, OrderedDict())
        let mut p = b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\nq\x00((X\x07\x00\x00\x00storageq\x01ctorch\nFloatStorage\nq\x02X\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x02tQK\x00K\x02\x85K\x01\x85\x89ccollections\nOrderedDict\n)Rtq\x03R".to_vec();
        p.extend(b"\x8a\x02\x00\xff"); // LONG1 -256
        p.extend(b"\x86.");
        let Value::Tuple(t) = load(&p).unwrap() else {
            panic!()
        };
        let Value::Call { module, name, args } = &t[0] else {
            panic!("{:?}", t[0])
        };
        assert_eq!(
            (module.as_str(), name.as_str()),
            ("torch._utils", "_rebuild_tensor_v2")
        );
        assert_eq!(args.len(), 6);
        let Value::Persistent(pid) = &args[0] else {
            panic!()
        };
        let Value::Tuple(pid) = &**pid else { panic!() };
        assert_eq!(pid[2].as_str(), Some("0"));
        assert!(matches!(&args[5], Value::Dict(_)));
        assert_eq!(t[1].as_int(), Some(-256));
    }

    #[test]
    fn unknown_and_unsupported_opcodes_are_named_with_their_offset() {
        let e = load(b"\x80\x02K\x01\xff.").unwrap_err();
        assert_eq!(e.offset, 4);
        assert!(e.message.contains("unknown opcode 0xff"), "{e}");
        let e = load(b"\x80\x02I1\n.").unwrap_err();
        assert_eq!(
            (e.offset, e.message.contains("opcode INT (0x49)")),
            (2, true),
            "{e}"
        );
        let e = load(b"\x80\x02X\x09\x00\x00\x00abc").unwrap_err();
        assert!(e.message.contains("runs past the end"), "{e}");
        let e = load(b"\x80\x02K\x01").unwrap_err();
        assert!(e.message.contains("without STOP"), "{e}");
    }
}
