//! X-series control table: addresses and field sizes, Operating Mode values, Hardware Error
//! Status bits, and the model numbers this driver knows.

/// X-series control table addresses (and field sizes in bytes).
pub mod addr {
    pub const MODEL_NUMBER: u16 = 0; // 2
    pub const FIRMWARE_VERSION: u16 = 6; // 1
    pub const ID: u16 = 7; // 1
    pub const BAUD_RATE: u16 = 8; // 1
    pub const RETURN_DELAY_TIME: u16 = 9; // 1, 2 µs units
    pub const OPERATING_MODE: u16 = 11; // 1
    pub const CURRENT_LIMIT: u16 = 38; // 2
    pub const VELOCITY_LIMIT: u16 = 44; // 4
    pub const MAX_POSITION_LIMIT: u16 = 48; // 4
    pub const MIN_POSITION_LIMIT: u16 = 52; // 4
    /// First address of the RAM area; everything below is EEPROM.
    pub const RAM_START: u16 = 64;
    pub const TORQUE_ENABLE: u16 = 64; // 1
    pub const STATUS_RETURN_LEVEL: u16 = 68; // 1
    pub const HARDWARE_ERROR_STATUS: u16 = 70; // 1
    pub const GOAL_CURRENT: u16 = 102; // 2
    pub const GOAL_VELOCITY: u16 = 104; // 4
    pub const GOAL_POSITION: u16 = 116; // 4
    pub const PRESENT_CURRENT: u16 = 126; // 2
    pub const PRESENT_VELOCITY: u16 = 128; // 4
    pub const PRESENT_POSITION: u16 = 132; // 4
    pub const PRESENT_INPUT_VOLTAGE: u16 = 144; // 2, 0.1 V
    pub const PRESENT_TEMPERATURE: u16 = 146; // 1, °C
}

/// Operating Mode (address 11) values.
pub mod mode {
    pub const CURRENT: u8 = 0;
    pub const VELOCITY: u8 = 1;
    pub const POSITION: u8 = 3;
    pub const EXTENDED_POSITION: u8 = 4;
    pub const CURRENT_BASED_POSITION: u8 = 5;
    pub const PWM: u8 = 16;
}

/// Hardware Error Status (address 70) bits.
pub mod hw_error {
    pub const INPUT_VOLTAGE: u8 = 0x01;
    pub const OVERHEATING: u8 = 0x04;
    pub const MOTOR_ENCODER: u8 = 0x08;
    pub const ELECTRICAL_SHOCK: u8 = 0x10;
    pub const OVERLOAD: u8 = 0x20;
}

/// A model number's name, where known.
pub fn model_name(model: u16) -> Option<&'static str> {
    Some(match model {
        1000 => "XH430-W350",
        1010 => "XH430-W210",
        1020 => "XM430-W350",
        1030 => "XM430-W210",
        1060 => "XL430-W250",
        1070 => "XC430-W150",
        1080 => "XC430-W240",
        1100 => "XH540-W270",
        1110 => "XH540-W150",
        1120 => "XM540-W270",
        1130 => "XM540-W150",
        1190 => "XL330-M077",
        1200 => "XL330-M288",
        _ => return None,
    })
}
