/* MPU-6050 over I2C: wake-up and full-scale configuration, and the 14-byte burst read of accelerometer and gyro. */
#include "bridge_mpu6050.h"

#include "bridge_board.h"

static int write_reg(uint8_t reg, uint8_t value)
{
    uint8_t b[2] = {reg, value};
    return board_i2c_write(MPU6050_ADDR, b, 2);
}

int mpu6050_init(void)
{
    uint8_t who = 0;
    if (board_i2c_read_reg(MPU6050_ADDR, MPU6050_REG_WHO_AM_I, &who, 1) || (who & 0x7E) != MPU6050_WHO_AM_I)
        return -1;
    if (write_reg(MPU6050_REG_PWR_MGMT_1, 0x01)) /* out of sleep, clock from the X gyro PLL */
        return -1;
    if (write_reg(MPU6050_REG_CONFIG, 0x01)) /* DLPF 184 Hz accel / 188 Hz gyro, 1 kHz internal rate */
        return -1;
    if (write_reg(MPU6050_REG_SMPLRT_DIV, 0x00)) /* sample rate 1 kHz / (1 + 0) */
        return -1;
    if (write_reg(MPU6050_REG_GYRO_CONFIG, (uint8_t)(BRIDGE_IMU_GYRO_FS_SEL << 3)))
        return -1;
    if (write_reg(MPU6050_REG_ACCEL_CONFIG, (uint8_t)(BRIDGE_IMU_ACCEL_FS_SEL << 3)))
        return -1;
    return 0;
}

int mpu6050_read(int16_t out[6])
{
    uint8_t b[14]; /* ACCEL_XOUT_H ... GYRO_ZOUT_L, big-endian, TEMP_OUT in the middle */
    if (board_i2c_read_reg(MPU6050_ADDR, MPU6050_REG_ACCEL_XOUT_H, b, sizeof b))
        return -1;
    for (int k = 0; k < 3; k++) {
        out[k] = (int16_t)(uint16_t)((b[2 * k] << 8) | b[2 * k + 1]);
        out[3 + k] = (int16_t)(uint16_t)((b[8 + 2 * k] << 8) | b[9 + 2 * k]);
    }
    return 0;
}
