"""What a compiled shared library is built for, exports and needs: ELF (Linux), PE (Windows DLL)
and Mach-O (macOS dylib, thin or universal), read from the file's own headers.

The FMU build checks every binary it packs with these readers (architecture, exports limited to
the FMI functions, glibc symbol versions not above the floor, stripped); the tests check the
readers against binutils/LLVM where those are installed. Only 64-bit little-endian images are
read: every FMU platform of this project is one.

    >>> [s.machine for s in read_library(Path("binaries/darwin64/duffing_plant.dylib"))]  # doctest: +SKIP
    ['x86_64', 'aarch64']
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from pathlib import Path

from ..errors import LibraryFormatError


@dataclass(frozen=True)
class LibraryInfo:
    """One architecture of a shared library (a universal Mach-O file holds several)."""

    format: str                     # 'elf', 'pe' or 'macho'
    machine: str                    # 'x86_64' or 'aarch64' (else the raw machine number)
    exports: frozenset[str]         # defined, exported symbols (Mach-O: without the leading '_')
    libraries: tuple[str, ...]      # DT_NEEDED / imported DLLs / LC_LOAD_DYLIB, in file order
    stripped: bool                  # no static symbol table (ELF, PE) / no local symbols (Mach-O)
    # ELF: (symbol, version) of every versioned undefined symbol, e.g. ('pow', 'GLIBC_2.29')
    symbol_versions: frozenset[tuple[str, str]] = frozenset()
    # Mach-O: minimum OS version ('10.15') and whether the image carries a code signature
    min_os: str | None = None
    code_signature: bool = False


def read_library(path) -> list[LibraryInfo]:
    """The architectures of the shared library at `path` (one entry unless universal Mach-O)."""
    return parse_library(Path(path).read_bytes())


def parse_library(data: bytes) -> list[LibraryInfo]:
    """As read_library, from the file's bytes; LibraryFormatError when they are not one."""
    try:
        if data[:4] == b"\x7fELF":
            return [_parse_elf(data)]
        if data[:2] == b"MZ":
            return [_parse_pe(data)]
        if data[:4] == b"\xcf\xfa\xed\xfe":
            return [_parse_macho(data)]
        if data[:4] == b"\xca\xfe\xba\xbe":
            return [_parse_macho(data[offset:offset + size]) for offset, size in _fat_slices(data)]
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise LibraryFormatError(f"truncated or damaged header ({exc})") from None
    raise LibraryFormatError("not an ELF, PE or Mach-O file")


def _cstr(data: bytes, offset: int) -> str:
    end = data.index(b"\0", offset)
    return data[offset:end].decode("utf-8")


def glibc_version(version: str) -> tuple[int, ...] | None:
    """(2, 29) for 'GLIBC_2.29'; None for other version names (GLIBC_PRIVATE, GCC_3.0, ...)."""
    if not version.startswith("GLIBC_"):
        return None
    try:
        return tuple(int(p) for p in version[6:].split("."))
    except ValueError:
        return None


# ---- ELF ------------------------------------------------------------------------------------

_ELF_MACHINES = {62: "x86_64", 183: "aarch64"}
_SHT_SYMTAB, _SHT_DYNAMIC, _SHT_DYNSYM = 2, 6, 11
_SHT_VERDEF, _SHT_VERNEED, _SHT_VERSYM = 0x6FFFFFFD, 0x6FFFFFFE, 0x6FFFFFFF


@dataclass(frozen=True)
class _Section:
    type: int
    offset: int
    size: int
    link: int
    entsize: int


def _elf_sections(data: bytes) -> list[_Section]:
    if data[4] != 2 or data[5] != 1:
        raise LibraryFormatError("only 64-bit little-endian ELF is read")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = []
    for i in range(shnum):
        _, sh_type, _, _, offset, size, link, _, _, entsize = struct.unpack_from(
            "<IIQQQQIIQQ", data, shoff + i * shentsize)
        sections.append(_Section(sh_type, offset, size, link, entsize))
    return sections


def _elf_symbols(data: bytes, sections, section: _Section):
    """(name, info, other, shndx) of each entry of a symbol table section."""
    strtab = sections[section.link].offset
    for k in range(section.size // 24):
        name, info, other, shndx = struct.unpack_from("<IBBH", data, section.offset + 24 * k)
        yield _cstr(data, strtab + name), info, other, shndx


def _elf_version_names(data: bytes, sections) -> dict[int, str]:
    """Version index -> name, from the version needs (and definitions) of the file."""
    names = {}
    for sec in sections:
        strtab = sections[sec.link].offset if sec.type in (_SHT_VERNEED, _SHT_VERDEF) else 0
        if sec.type == _SHT_VERNEED:
            offset = sec.offset
            while True:
                _, count, _, aux, nxt = struct.unpack_from("<HHIII", data, offset)
                a = offset + aux
                for _ in range(count):
                    _, _, index, name, anext = struct.unpack_from("<IHHII", data, a)
                    names[index] = _cstr(data, strtab + name)
                    a += anext
                if not nxt:
                    break
                offset += nxt
        elif sec.type == _SHT_VERDEF:
            offset = sec.offset
            while True:
                _, _, index, count, _, aux, nxt = struct.unpack_from("<HHHHIII", data, offset)
                if count:
                    name, = struct.unpack_from("<I", data, offset + aux)
                    names[index] = _cstr(data, strtab + name)
                if not nxt:
                    break
                offset += nxt
    return names


def _parse_elf(data: bytes) -> LibraryInfo:
    sections = _elf_sections(data)
    machine_no, = struct.unpack_from("<H", data, 0x12)
    by_type = {}
    for sec in sections:
        by_type.setdefault(sec.type, sec)
    exports, versions, libraries = set(), set(), []
    dynsym = by_type.get(_SHT_DYNSYM)
    if dynsym is not None:
        version_names = _elf_version_names(data, sections)
        versym = by_type.get(_SHT_VERSYM)
        for k, (name, info, other, shndx) in enumerate(_elf_symbols(data, sections, dynsym)):
            if not name:
                continue
            bind, vis = info >> 4, other & 3
            if shndx != 0 and bind in (1, 2) and vis in (0, 3):      # GLOBAL/WEAK, DEFAULT/PROTECTED
                exports.add(name)
            if shndx == 0 and versym is not None:
                index, = struct.unpack_from("<H", data, versym.offset + 2 * k)
                version = version_names.get(index & 0x7FFF)
                if version is not None:
                    versions.add((name, version))
    dynamic = by_type.get(_SHT_DYNAMIC)
    if dynamic is not None:
        strtab = sections[dynamic.link].offset
        for k in range(dynamic.size // 16):
            tag, value = struct.unpack_from("<qQ", data, dynamic.offset + 16 * k)
            if tag == 0:
                break
            if tag == 1:                                             # DT_NEEDED
                libraries.append(_cstr(data, strtab + value))
    return LibraryInfo("elf", _ELF_MACHINES.get(machine_no, str(machine_no)), frozenset(exports),
                       tuple(libraries), _SHT_SYMTAB not in by_type, frozenset(versions))


def elf_symbol_definitions(data: bytes) -> dict[str, list[tuple[str, bool]]]:
    """Defined dynamic symbols of an ELF library (e.g. libm.so.6): name -> [(version, is the
    default version)], as `objdump -T` shows them (`pow@@GLIBC_2.29` and `pow@GLIBC_2.2.5`)."""
    sections = _elf_sections(data)
    names = _elf_version_names(data, sections)
    dynsym = next(s for s in sections if s.type == _SHT_DYNSYM)
    versym = next((s for s in sections if s.type == _SHT_VERSYM), None)
    found: dict[str, list[tuple[str, bool]]] = {}
    for k, (name, _info, _, shndx) in enumerate(_elf_symbols(data, sections, dynsym)):
        if not name or shndx == 0 or versym is None:
            continue
        index, = struct.unpack_from("<H", data, versym.offset + 2 * k)
        version = names.get(index & 0x7FFF)
        if version is not None and index & 0x7FFF > 1:
            found.setdefault(name, []).append((version, not index & 0x8000))
    return found


# ---- PE -------------------------------------------------------------------------------------

_PE_MACHINES = {0x8664: "x86_64", 0xAA64: "aarch64"}


def _parse_pe(data: bytes) -> LibraryInfo:
    pe, = struct.unpack_from("<I", data, 0x3C)
    if data[pe:pe + 4] != b"PE\0\0":
        raise LibraryFormatError("no PE signature")
    machine_no, nsections, _, symtab, nsyms, opt_size, _ = struct.unpack_from("<HHIIIHH", data, pe + 4)
    opt = pe + 24
    magic, = struct.unpack_from("<H", data, opt)
    if magic != 0x20B:
        raise LibraryFormatError("only PE32+ (64-bit) images are read")
    ndirs, = struct.unpack_from("<I", data, opt + 108)
    dirs = [struct.unpack_from("<II", data, opt + 112 + 8 * i) for i in range(min(ndirs, 16))]
    sections = [struct.unpack_from("<IIII", data, opt + opt_size + 40 * i + 8) for i in range(nsections)]

    def offset_of(rva: int) -> int:
        for vsize, vaddr, raw_size, raw_ptr in sections:
            if vaddr <= rva < vaddr + max(vsize, raw_size):
                return raw_ptr + rva - vaddr
        raise LibraryFormatError(f"RVA {rva:#x} lies in no section")

    exports = set()
    if dirs and dirs[0][0]:
        e = offset_of(dirs[0][0])
        nnames, = struct.unpack_from("<I", data, e + 24)
        names_rva, = struct.unpack_from("<I", data, e + 32)
        for i in range(nnames):
            rva, = struct.unpack_from("<I", data, offset_of(names_rva) + 4 * i)
            exports.add(_cstr(data, offset_of(rva)))
    libraries = []
    if len(dirs) > 1 and dirs[1][0]:
        d = offset_of(dirs[1][0])
        while True:
            lookup, _, _, name_rva, thunk = struct.unpack_from("<IIIII", data, d)
            if not (lookup or name_rva or thunk):
                break
            libraries.append(_cstr(data, offset_of(name_rva)))
            d += 20
    return LibraryInfo("pe", _PE_MACHINES.get(machine_no, hex(machine_no)), frozenset(exports),
                       tuple(libraries), symtab == 0 and nsyms == 0)


# ---- Mach-O ---------------------------------------------------------------------------------

_MACHO_CPUS = {0x01000007: "x86_64", 0x0100000C: "aarch64"}
_LC_SYMTAB, _LC_LOAD_DYLIB, _LC_CODE_SIGNATURE = 0x2, 0xC, 0x1D
_LC_VERSION_MIN_MACOSX, _LC_BUILD_VERSION, _LC_UUID = 0x24, 0x32, 0x1B
_LC_DYLD_INFO_ONLY, _LC_DYLD_EXPORTS_TRIE = 0x80000022, 0x80000033
_N_STAB, _N_TYPE, _N_EXT, _N_SECT = 0xE0, 0x0E, 0x01, 0x0E


def _fat_slices(data: bytes) -> list[tuple[int, int]]:
    count, = struct.unpack_from(">I", data, 4)
    return [struct.unpack_from(">II", data, 8 + 20 * i + 8) for i in range(count)]


def _uleb(data: bytes, offset: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[offset]
        offset += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, offset


def _trie_exports(data: bytes, start: int, size: int) -> set[str]:
    """Names in a dyld export trie (the table dyld resolves symbols from)."""
    names, todo, seen = set(), [(start, "")], set()
    while todo:
        node, prefix = todo.pop()
        if node in seen or not start <= node < start + size:
            continue
        seen.add(node)
        terminal, p = _uleb(data, node)
        if terminal:
            names.add(prefix)
        p += terminal
        children, p = data[p], p + 1
        for _ in range(children):
            end = data.index(b"\0", p)
            edge = data[p:end].decode("utf-8")
            child, p = _uleb(data, end + 1)
            todo.append((start + child, prefix + edge))
    return names


def _version_text(packed: int) -> str:
    major, minor, patch = packed >> 16, (packed >> 8) & 0xFF, packed & 0xFF
    return f"{major}.{minor}" + (f".{patch}" if patch else "")


def _parse_macho(data: bytes) -> LibraryInfo:
    if data[:4] != b"\xcf\xfa\xed\xfe":
        raise LibraryFormatError("only 64-bit little-endian Mach-O is read")
    cpu, _, filetype, ncmds, _, _, _ = struct.unpack_from("<IIIIIII", data, 4)
    if filetype != 6:
        raise LibraryFormatError(f"Mach-O file type {filetype} is not a dylib (6)")
    offset = 32
    libraries, symtab_exports, trie, min_os, signed, debug = [], set(), None, None, False, False
    local, imported = set(), set()
    for _ in range(ncmds):
        cmd, size = struct.unpack_from("<II", data, offset)
        if cmd == _LC_SYMTAB:
            symoff, nsyms, stroff, _ = struct.unpack_from("<IIII", data, offset + 8)
            for k in range(nsyms):
                strx, ntype, _, _, _ = struct.unpack_from("<IBBHQ", data, symoff + 16 * k)
                name = _cstr(data, stroff + strx)
                if ntype & _N_STAB:
                    debug = True
                elif ntype & _N_TYPE == _N_SECT:
                    (symtab_exports if ntype & _N_EXT else local).add(name)
                elif ntype & _N_TYPE == 0 and ntype & _N_EXT:
                    imported.add(name)
        elif cmd == _LC_LOAD_DYLIB:
            name_offset, = struct.unpack_from("<I", data, offset + 8)
            libraries.append(_cstr(data, offset + name_offset))
        elif cmd == _LC_DYLD_EXPORTS_TRIE:
            trie = struct.unpack_from("<II", data, offset + 8)
        elif cmd == _LC_DYLD_INFO_ONLY:
            export_off, export_size = struct.unpack_from("<II", data, offset + 40)
            if export_size:
                trie = (export_off, export_size)
        elif cmd == _LC_CODE_SIGNATURE:
            signed = True
        elif cmd == _LC_BUILD_VERSION:
            min_os = _version_text(struct.unpack_from("<I", data, offset + 12)[0])
        elif cmd == _LC_VERSION_MIN_MACOSX:
            min_os = _version_text(struct.unpack_from("<I", data, offset + 8)[0])
        offset += size
    # dyld resolves from the export trie; the symbol table is the fallback of old images
    names = _trie_exports(data, *trie) if trie else symtab_exports
    exports = frozenset(n[1:] if n.startswith("_") else n for n in names)
    # stripped: no debug entries and no local symbols but the stubs the linker makes for the
    # imported functions (zig's arm64 linker names them <import>__thunk and keeps them)
    stripped = not debug and all(n.endswith("__thunk") and n[:-7] in imported for n in local)
    return LibraryInfo("macho", _MACHO_CPUS.get(cpu, hex(cpu)), exports, tuple(libraries), stripped,
                       min_os=min_os, code_signature=signed)


def universal_macho(slices: list[bytes]) -> bytes:
    """A universal ("fat") Mach-O file holding the thin 64-bit `slices`, x86_64 first, each at
    an offset aligned to its page size (4 KiB x86_64, 16 KiB arm64), as lipo lays them out."""
    entries = []
    for data in slices:
        if data[:4] != b"\xcf\xfa\xed\xfe":
            raise LibraryFormatError("a slice of a universal binary must be a thin 64-bit Mach-O")
        cpu, subtype = struct.unpack_from("<II", data, 4)
        entries.append((cpu, subtype, 14 if cpu == 0x0100000C else 12, data))
    entries.sort(key=lambda e: (e[0] != 0x01000007, e[0]))
    header = struct.pack(">II", 0xCAFEBABE, len(entries))
    offset, table, body = 8 + 20 * len(entries), b"", b""
    for cpu, subtype, align, data in entries:
        start = -(-offset // (1 << align)) * (1 << align)
        body += b"\0" * (start - offset) + data
        table += struct.pack(">IIIII", cpu, subtype, start, len(data), align)
        offset = start + len(data)
    return header + table + body


_CSMAGIC_EMBEDDED_SIGNATURE, _CSMAGIC_CODEDIRECTORY = 0xFADE0CC0, 0xFADE0C02


def _macho_commands(data: bytes):
    """(cmd, offset) of every load command of a thin 64-bit Mach-O image."""
    ncmds, = struct.unpack_from("<I", data, 16)
    offset = 32
    for _ in range(ncmds):
        cmd, size = struct.unpack_from("<II", data, offset)
        yield cmd, offset
        offset += size


def macho_page_hashes(data: bytes) -> list[tuple[int, bytes]]:
    """(file offset, hash) of every code slot of the image's embedded signature, recomputed
    from its bytes (SHA-256 or SHA-1 of each page up to the code limit); [] if unsigned."""
    slots = []
    for cmd, offset in _macho_commands(data):
        if cmd != _LC_CODE_SIGNATURE:
            continue
        sig, _ = struct.unpack_from("<II", data, offset + 8)
        magic, _, count = struct.unpack_from(">III", data, sig)
        if magic != _CSMAGIC_EMBEDDED_SIGNATURE:
            raise LibraryFormatError("unknown code signature format")
        for k in range(count):
            _, blob = struct.unpack_from(">II", data, sig + 12 + 8 * k)
            cd = sig + blob
            if struct.unpack_from(">I", data, cd)[0] != _CSMAGIC_CODEDIRECTORY:
                continue
            hash_offset, = struct.unpack_from(">I", data, cd + 16)
            n_code, code_limit = struct.unpack_from(">II", data, cd + 28)
            hash_size, hash_type, _, page_log2 = struct.unpack_from(">BBBB", data, cd + 36)
            algorithm = {1: "sha1", 2: "sha256"}.get(hash_type)
            if algorithm is None:
                raise LibraryFormatError(f"code signature hash type {hash_type} is not read")
            page = 1 << page_log2
            for i in range(n_code):
                digest = hashlib.new(algorithm, data[i * page:min((i + 1) * page, code_limit)]).digest()
                slots.append((cd + hash_offset + i * hash_size, digest[:hash_size]))
    return slots


_LINKEDIT_DATA_COMMANDS = {0x1D, 0x1E, 0x26, 0x29, 0x2B, 0x2E, 0x80000033, 0x80000034}


def _linkedit_gaps(data: bytes) -> list[tuple[int, int]]:
    """[start, end) byte ranges of __LINKEDIT that no load command points at (padding)."""
    used, linkedit = [], None
    for cmd, offset in _macho_commands(data):
        if cmd == 0x19 and data[offset + 8:offset + 24].rstrip(b"\0") == b"__LINKEDIT":
            linkedit = struct.unpack_from("<QQ", data, offset + 40)          # fileoff, filesize
        elif cmd in (0x22, _LC_DYLD_INFO_ONLY):
            fields = struct.unpack_from("<10I", data, offset + 8)
            used += list(zip(fields[0::2], fields[1::2]))
        elif cmd == _LC_SYMTAB:
            symoff, nsyms, stroff, strsize = struct.unpack_from("<IIII", data, offset + 8)
            used += [(symoff, 16 * nsyms), (stroff, strsize)]
        elif cmd == 0xB:                                                     # LC_DYSYMTAB
            f = struct.unpack_from("<18I", data, offset + 8)
            used += [(f[6], 8 * f[7]), (f[8], 4 * f[9]), (f[10], 8 * f[11]), (f[12], 4 * f[13]),
                     (f[14], 8 * f[15]), (f[16], 8 * f[17])]
        elif cmd in _LINKEDIT_DATA_COMMANDS:
            used.append(struct.unpack_from("<II", data, offset + 8))
    if linkedit is None:
        return []
    gaps, position = [], linkedit[0]
    for start, size in sorted((o, n) for o, n in used if n):
        if start > position:
            gaps.append((position, start))
        position = max(position, start + size)
    if position < linkedit[0] + linkedit[1]:
        gaps.append((position, linkedit[0] + linkedit[1]))
    return gaps


def _sleb(data: bytes, offset: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[offset]
        offset += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return (value - (1 << shift) if byte & 0x40 else value), offset


def _bound_addresses(data: bytes, start: int, size: int, segments: list[int]) -> dict[int, str]:
    """address -> symbol name of every pointer the dyld bind (or lazy bind) opcodes bind."""
    bound, p, end = {}, start, start + size
    name, address = None, 0
    while p < end:
        byte = data[p]
        p += 1
        op, imm = byte & 0xF0, byte & 0x0F
        if op in (0x00, 0x10, 0x30, 0x50):          # DONE (lazy: entry end), ordinal, special, type
            continue
        if op == 0x20:                                # SET_DYLIB_ORDINAL_ULEB
            _, p = _uleb(data, p)
        elif op == 0x40:                              # SET_SYMBOL_TRAILING_FLAGS_IMM
            q = data.index(b"\0", p)
            name, p = data[p:q].decode("utf-8"), q + 1
        elif op == 0x60:                              # SET_ADDEND_SLEB
            _, p = _sleb(data, p)
        elif op == 0x70:                              # SET_SEGMENT_AND_OFFSET_ULEB
            offset, p = _uleb(data, p)
            address = segments[imm] + offset
        elif op == 0x80:                              # ADD_ADDR_ULEB
            delta, p = _uleb(data, p)
            address = (address + delta) & 0xFFFFFFFFFFFFFFFF
        elif op == 0x90:                              # DO_BIND
            bound[address], address = name, address + 8
        elif op == 0xA0:                              # DO_BIND_ADD_ADDR_ULEB
            delta, p = _uleb(data, p)
            bound[address] = name
            address = (address + 8 + delta) & 0xFFFFFFFFFFFFFFFF
        elif op == 0xB0:                              # DO_BIND_ADD_ADDR_IMM_SCALED
            bound[address], address = name, address + 8 + 8 * imm
        elif op == 0xC0:                              # DO_BIND_ULEB_TIMES_SKIPPING_ULEB
            count, p = _uleb(data, p)
            skip, p = _uleb(data, p)
            for _ in range(count):
                bound[address], address = name, address + 8 + skip
        else:
            raise LibraryFormatError(f"unknown bind opcode {byte:#x}")
    return bound


_INDIRECT_SYMBOL_LOCAL = 0x80000000


def _fix_indirect_symbols(out: bytearray) -> None:
    """Rewrite the indirect symbol entries of the pointer sections (__got, __la_symbol_ptr)
    from the bind information: the index of the imported symbol a slot is bound to, else
    INDIRECT_SYMBOL_LOCAL. zig's arm64 linker writes them shifted and leaves the last ones
    uninitialized when the GOT also holds local entries (seen with zig 0.17.1)."""
    data = bytes(out)
    segments, sections, bound, symbols, indirect = [], [], {}, None, None
    info = None
    for cmd, offset in _macho_commands(data):
        if cmd == 0x19:                                                     # LC_SEGMENT_64
            segments.append(struct.unpack_from("<Q", data, offset + 24)[0])
            nsects, = struct.unpack_from("<I", data, offset + 64)
            for k in range(nsects):
                sec = offset + 72 + 80 * k
                addr, size = struct.unpack_from("<QQ", data, sec + 32)
                flags, reserved1 = struct.unpack_from("<II", data, sec + 64)
                if flags & 0xFF in (0x6, 0x7):     # S_NON_LAZY / S_LAZY_SYMBOL_POINTERS
                    sections.append((addr, size // 8, reserved1))
        elif cmd in (0x22, _LC_DYLD_INFO_ONLY):
            info = struct.unpack_from("<10I", data, offset + 8)
        elif cmd == _LC_SYMTAB:
            symbols = struct.unpack_from("<IIII", data, offset + 8)
        elif cmd == 0xB:
            indirect = struct.unpack_from("<II", data, offset + 8 + 48)        # indirectsymoff, n
    if info is None or symbols is None or indirect is None or not sections:
        return
    for start, size in ((info[2], info[3]), (info[6], info[7])):            # bind, lazy bind
        if size:
            bound.update(_bound_addresses(data, start, size, segments))
    symoff, nsyms, stroff, _ = symbols
    index_of = {}
    for k in range(nsyms):
        strx, ntype = struct.unpack_from("<IB", data, symoff + 16 * k)
        if ntype & _N_TYPE == 0 and ntype & _N_EXT:                         # undefined: an import
            index_of.setdefault(_cstr(data, stroff + strx), k)
    for addr, count, first in sections:
        for i in range(count):
            if first + i >= indirect[1]:
                break
            name = bound.get(addr + 8 * i)
            value = index_of.get(name, _INDIRECT_SYMBOL_LOCAL) if name else _INDIRECT_SYMBOL_LOCAL
            struct.pack_into("<I", out, indirect[0] + 4 * (first + i), value)


def normalize_macho_image(data: bytes) -> bytes:
    """The thin Mach-O image with its indirect symbol table rebuilt from the bind information,
    the padding of its __LINKEDIT segment zeroed, its LC_UUID set to a hash of its other bytes
    (the signature excluded) and its ad-hoc code signature's page hashes brought up to date.

    zig's arm64 Mach-O linker leaves uninitialized entries in the indirect symbol table (when
    the GOT holds local entries) and hashes them into the LC_UUID: links of identical inputs
    differ there (3 different images in 4 builds, measured with zig 0.17.1). With this, the
    same inputs give the same bytes. The page hashes are recomputed the way the linker computed them (tests:
    recomputing them on an untouched image changes nothing), so the signature stays valid."""
    out = bytearray(data)
    _fix_indirect_symbols(out)
    for start, end in _linkedit_gaps(data):
        out[start:end] = bytes(end - start)
    uuid_at = next((offset + 8 for cmd, offset in _macho_commands(data) if cmd == _LC_UUID), None)
    if uuid_at is not None:
        end = next((struct.unpack_from("<I", data, offset + 8)[0] for cmd, offset in _macho_commands(data)
                    if cmd == _LC_CODE_SIGNATURE), len(data))
        out[uuid_at:uuid_at + 16] = bytes(16)
        uuid = bytearray(hashlib.sha256(bytes(out[:end])).digest()[:16])
        uuid[6] = (uuid[6] & 0x0F) | 0x50             # RFC 4122 version 5 (name-based, SHA) bits
        uuid[8] = (uuid[8] & 0x3F) | 0x80
        out[uuid_at:uuid_at + 16] = uuid
    for position, digest in macho_page_hashes(bytes(out)):
        out[position:position + len(digest)] = digest
    return bytes(out)
