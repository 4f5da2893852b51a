//! critter firmware on ST's STM32F429I-DISC1: the app (`critter_app::firmware::Firmware`)
//! with the robot bus on bxCAN1 (PB8 RX, PB9 TX, to a 3.3 V CAN transceiver), the host link
//! on USART1 (the ST-LINK virtual COM port), SysTick as the millisecond clock, the thesis bank
//! and the step log in the 8 MiB SDRAM, the boot nonce from the RNG, the signing key compiled
//! in ([`key`]). Logs go out through defmt over RTT (`probe-rs attach`).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use critter_app::firmware::Firmware;
use critter_app::host_port::HostPort;
use critter_app::robot::{Robot, RobotConfig};
use critter_app::thesis_bank::{BankConfig, ThesisLearners};
use defmt_rtt as _;
use panic_probe as _;
use rand_core_06::RngCore;
use static_cell::StaticCell;
use stm32f4xx_hal::can::CanExt;
use stm32f4xx_hal::gpio::GpioExt;
use stm32f4xx_hal::pac;
use stm32f4xx_hal::prelude::*;
use stm32f4xx_hal::rcc::{Config, RccExt};
use stm32f4xx_hal::rng::RngExt;
use stm32f4xx_hal::serial::{self, SerialExt};

mod can;
mod clock;
mod key;
mod sdram;
mod uart;

use can::RobotBus;
use uart::HostUart;

/// The core clock: 168 MHz from the 8 MHz HSE (the ST-LINK's clock output), which also gives
/// the RNG an exact 48 MHz; APB1 (bxCAN, USART1's neighbours) at 42 MHz.
const SYSCLK_HZ: u32 = 168_000_000;
const APB1_HZ: u32 = 42_000_000;
/// Bytes of the host link's boot nonce.
const BOOT_NONCE_LEN: usize = 16;

type App = Firmware<'static, ThesisLearners<'static>, critter_app::bus_port::CanPort<RobotBus>>;

/// The app lives in RAM's .bss rather than on the 64 KiB stack.
static APP: StaticCell<App> = StaticCell::new();

defmt::timestamp!("{=u64:ms}", clock::millis());

/// Ends the boot on a fault of the board itself (never on outside input), with the reason in
/// the log, the wheels never having been driven.
fn halt(reason: &str) -> ! {
    defmt::error!("critter: boot stopped: {=str}", reason);
    loop {
        cortex_m::asm::wfi();
    }
}

#[entry]
fn main() -> ! {
    let (Some(dp), Some(cp)) = (pac::Peripherals::take(), cortex_m::Peripherals::take()) else {
        halt("the peripherals were taken twice")
    };
    let mut rcc = dp.RCC.freeze(
        Config::hse(8.MHz())
            .sysclk(SYSCLK_HZ.Hz())
            .pclk1(APB1_HZ.Hz())
            .require_pll48clk(),
    );
    if rcc.clocks.pclk1().raw() != APB1_HZ || rcc.clocks.sysclk().raw() != SYSCLK_HZ {
        halt("the clock tree is not 168/42 MHz, which the CAN bit timing assumes");
    }
    defmt::info!("critter-stm32f429i-disc1 {=str}", env!("CARGO_PKG_VERSION"));
    if key::IS_DEV_KEY {
        defmt::warn!(
            "this image holds the PUBLIC development key (CRITTER_ALLOW_DEV_KEY=1): anyone can \
             command the robot; flash a robot with KEY_FILE=its own key"
        );
    }

    let gpioa = dp.GPIOA.split(&mut rcc);
    let ports = sdram::SdramPins {
        b: dp.GPIOB.split(&mut rcc),
        c: dp.GPIOC.split(&mut rcc),
        d: dp.GPIOD.split(&mut rcc),
        e: dp.GPIOE.split(&mut rcc),
        f: dp.GPIOF.split(&mut rcc),
        g: dp.GPIOG.split(&mut rcc),
    };
    let mut delay = dp.TIM5.delay_us(&mut rcc);
    let (regions, spare) = match sdram::start(dp.FMC, ports, &rcc.clocks, &mut delay) {
        Ok(started) => started,
        Err(e) => {
            defmt::error!("SDRAM: {}", e);
            halt("the SDRAM does not work")
        }
    };
    defmt::info!(
        "SDRAM up: bank {=usize} bytes, step log {=usize} bytes",
        core::mem::size_of::<critter_learn::ThesisBank>(),
        regions.log.len()
    );
    // The green LED (LD3, PG13) says the board is up.
    let mut led = spare.pg13.into_push_pull_output();
    led.set_high();

    let mut nonce = [0u8; BOOT_NONCE_LEN];
    let mut rng = dp.RNG.constrain(&mut rcc);
    if rng.try_fill_bytes(&mut nonce).is_err() {
        halt("the RNG gives no boot nonce");
    }

    let learners = match ThesisLearners::new(regions.bank, BankConfig::THESIS) {
        Ok(learners) => learners,
        Err(_) => halt("the thesis bank does not configure"),
    };

    let serial_config = serial::Config::default().baudrate(uart::BAUD.bps());
    let Ok(usart) = dp
        .USART1
        .serial((gpioa.pa9, gpioa.pa10), serial_config, &mut rcc)
    else {
        halt("USART1 does not take 115,200 baud")
    };
    let mut host_io = HostUart::start(usart);
    let bus = RobotBus::start(dp.CAN1.can((spare.pb9, spare.pb8), &mut rcc));
    defmt::info!("CAN1 on the bus at {=u32} bit/s", can::BITRATE);

    clock::start(cp.SYST, SYSCLK_HZ);
    let robot = Robot::new(
        learners,
        regions.log,
        RobotConfig::default(),
        clock::millis(),
    );
    let fw = APP.init(Firmware::with_can(
        robot,
        HostPort::new(key::key(), nonce),
        bus,
    ));
    let mut last_report_ms = 0u64;
    loop {
        let now = clock::millis();
        let moved = match fw.poll_can(&mut host_io, now) {
            Ok(moved) => moved,
            Err(e) => match e {},
        };
        if now >= last_report_ms + 10_000 {
            last_report_ms = now;
            defmt::info!(
                "tick {=u32}, CAN transmit errors {=u32}, replaced {=u32}, {}, {}",
                fw.robot.last_tick(),
                fw.bus.transmit_errors,
                fw.bus.can.replaced,
                can::rx_losses(),
                uart::line_losses()
            );
        }
        if !moved {
            // Every interrupt that brings work (CAN, USART1) sets the event; SysTick wakes
            // the loop each millisecond for the clock's checks.
            cortex_m::asm::wfe();
        }
    }
}
