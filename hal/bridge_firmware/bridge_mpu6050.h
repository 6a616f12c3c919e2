/* MPU-6050 over I2C: wake-up and full-scale configuration, and the 14-byte burst read of accelerometer and gyro. */
#ifndef BRIDGE_MPU6050_H
#define BRIDGE_MPU6050_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" { /* the Arduino sketch is C++ */
#endif

#define MPU6050_ADDR 0x68 /* AD0 low */
#define MPU6050_REG_SMPLRT_DIV 0x19
#define MPU6050_REG_CONFIG 0x1A
#define MPU6050_REG_GYRO_CONFIG 0x1B
#define MPU6050_REG_ACCEL_CONFIG 0x1C
#define MPU6050_REG_ACCEL_XOUT_H 0x3B
#define MPU6050_REG_PWR_MGMT_1 0x6B
#define MPU6050_REG_WHO_AM_I 0x75
#define MPU6050_WHO_AM_I 0x68

/* full scale (FS_SEL / AFS_SEL 0..3): accel +-2/4/8/16 g, gyro +-250/500/1000/2000 deg/s.
 * The host's calibration.imu must match (defaults: +-16 g, +-2000 deg/s). */
#ifndef BRIDGE_IMU_ACCEL_FS_SEL
#define BRIDGE_IMU_ACCEL_FS_SEL 3
#endif
#ifndef BRIDGE_IMU_GYRO_FS_SEL
#define BRIDGE_IMU_GYRO_FS_SEL 3
#endif

/* 0 when the chip answered WHO_AM_I and took the configuration */
int mpu6050_init(void);
/* acc x, y, z then gyro x, y, z in raw counts; 0 on success (out unchanged on failure) */
int mpu6050_read(int16_t out[6]);

#ifdef __cplusplus
}
#endif

#endif
