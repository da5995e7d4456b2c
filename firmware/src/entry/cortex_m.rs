//! The Cortex-M7 entry (cortex-m-rt): the SysTick clock started, then the run; a HardFault
//! exits with code 3.

use cortex_m as _;
use cortex_m_rt::{entry, exception, ExceptionFrame};

#[entry]
fn main() -> ! {
    if let Some(p) = cortex_m::Peripherals::take() {
        quadbev_firmware::start_clock(p.SYST);
    }
    crate::run_case()
}

#[exception]
fn SysTick() {
    quadbev_firmware::systick_wrapped();
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    quadbev_firmware::exit(3)
}
