//! The only `unsafe` of the board: volatile access to the memory-mapped
//! registers of the CMSDK peripherals at their fixed mps2-an386 addresses.

/// One 32-bit peripheral register.
#[derive(Clone, Copy)]
pub struct Reg(pub usize);

impl Reg {
    pub fn read(self) -> u32 {
        // SAFETY: `self.0` is a register address of the mps2-an386 memory map (see main.rs);
        // reads have no side effects beyond the device's own (UART DATA pops a byte).
        unsafe { core::ptr::read_volatile(self.0 as *const u32) }
    }

    pub fn write(self, v: u32) {
        // SAFETY: as for `read`; the address is a writable register of the device.
        unsafe { core::ptr::write_volatile(self.0 as *mut u32, v) }
    }
}
