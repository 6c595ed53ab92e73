//! HRESULTs as data (spec §4): the code a reply carries in its function-ID
//! slot, with names for the known codes. A failure code is a valid reply, not a
//! decode error; callers decide what it means.

use std::fmt;

/// A b-CAP HRESULT (signed 32-bit; negative = failure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct HResult(pub i32);

macro_rules! codes {
    ($($name:ident = $hex:literal, $doc:literal;)*) => {
        impl HResult {
            $(
                #[doc = $doc]
                pub const $name: HResult = HResult($hex as u32 as i32);
            )*

            /// The symbolic name of a known code, e.g. `"E_INVALIDARG"`.
            pub fn name(self) -> Option<&'static str> {
                match self {
                    $(HResult::$name => Some(stringify!($name)),)*
                    _ => None,
                }
            }
        }
    };
}

codes! {
    S_OK = 0x0000_0000u32, "Success.";
    S_FALSE = 0x0000_0001u32, "Success, \"false\".";
    S_EXECUTING = 0x0000_0900u32, "Keep-alive: the request is still executing (not a final reply, spec §1.9).";
    E_NOTIMPL = 0x8000_4001u32, "Function not implemented.";
    E_POINTER = 0x8000_4003u32, "Invalid pointer.";
    E_ABORT = 0x8000_4004u32, "Aborted.";
    E_FAIL = 0x8000_4005u32, "Unspecified failure.";
    E_UNEXPECTED = 0x8000_FFFFu32, "Unexpected failure.";
    E_ACCESSDENIED = 0x8007_0005u32, "Access denied.";
    E_HANDLE = 0x8007_0006u32, "Invalid handle.";
    E_OUTOFMEMORY = 0x8007_000Eu32, "Out of memory.";
    E_INVALIDARG = 0x8007_0057u32, "Invalid argument or bad function ID.";
    DISP_E_TYPEMISMATCH = 0x8002_0005u32, "VARIANT type conversion failed.";
    DISP_E_BADVARTYPE = 0x8002_0008u32, "Bad VARIANT type.";
    DISP_E_OVERFLOW = 0x8002_000Au32, "Overflow.";
    DISP_E_BADINDEX = 0x8002_000Bu32, "Bad index.";
    E_INVALIDPACKET = 0x8001_0000u32, "Malformed b-CAP packet.";
    E_CAO_VARIANT_TYPE_NOSUPPORT = 0x8000_0203u32, "VARIANT type not supported.";
    E_CAO_OBJECT_NOTFOUND = 0x8000_0204u32, "Object not found.";
    E_CAO_PROV_INVALID = 0x8000_0201u32, "Invalid provider name.";
    E_CAO_NOT_WRITABLE = 0x8000_020Au32, "Not writable.";
    E_CAO_CMD_EXECUTE = 0x8000_020Bu32, "Command execution failed.";
    E_CANCEL = 0x8000_0403u32, "Cancelled.";
    E_TIMEOUT = 0x8000_0900u32, "Timeout (client-side or InvokeTimeout).";
    E_NOT_CONNECTED = 0x8000_0902u32, "Not connected.";
    E_NOT_USE = 0x8000_0903u32, "Not usable.";
    E_INVALID_CMD_NAME = 0x8000_0904u32, "Unknown Execute command name.";
    E_MAX_OBJECT = 0x8000_0905u32, "Too many objects.";
    E_ALREADY_REGISTER = 0x8000_0906u32, "Already registered.";
    E_TOO_MUCH_DATA = 0x8000_0909u32, "Packet too large for the transport.";
    E_MAX_CONNECT = 0x8000_090Bu32, "Too many connections.";
    E_BUSY_PROC = 0x8091_00AAu32, "Busy: a request is already executing on this connection.";
}

impl HResult {
    /// True for failure codes (negative), the clients' rule (spec §4).
    pub fn is_error(self) -> bool {
        self.0 < 0
    }
}

impl fmt::Display for HResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hex = self.0 as u32;
        match self.name() {
            Some(name) => write!(f, "{name} (0x{hex:08X})"),
            None => write!(f, "HRESULT 0x{hex:08X}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_codes_have_names_and_unknown_ones_print_hex() {
        assert_eq!(HResult(-2147024809), HResult::E_INVALIDARG);
        assert_eq!(HResult::E_BUSY_PROC.to_string(), "E_BUSY_PROC (0x809100AA)");
        assert_eq!(HResult(0x0F20_0501).to_string(), "HRESULT 0x0F200501");
        assert!(HResult::E_FAIL.is_error() && !HResult::S_EXECUTING.is_error());
    }
}
