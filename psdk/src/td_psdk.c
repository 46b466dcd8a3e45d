/* The aircraft side on DJI's Payload SDK (built only with PSDK_ROOT: make -C psdk PSDK_ROOT=...).
 *
 * Start-up, once: the OSAL (POSIX threads, semaphores, clocks) and UART handlers PSDK needs on
 * Linux, DjiCore_Init with the user's app credentials (--platform-option APP_INFO_FILE; they never
 * live in this repository), the flight-controller subscriptions in three frequency classes (50,
 * 10, 1 Hz), the flight controller, gimbal and camera managers, DjiCore_ApplicationStart. Nothing
 * is subscribed, unsubscribed or restarted after that. The subscriptions have no callbacks: the
 * bridge's loop reads each topic's newest value (DjiFcSubscription_GetLatestValueOfTopic) every
 * 20 ms, so telemetry, RC sticks and authority all arrive on one thread, under the bridge's lock;
 * the joystick-authority callback (a PSDK thread) takes the same lock.
 *
 * APP_INFO_FILE holds key = value lines (# comments): app_name, app_id, app_key, app_license,
 * developer_account (from the user's app at developer.dji.com), and optionally baud_rate
 * (460800), uart0 (/dev/ttyUSB0), uart1 (/dev/ttyACM0), mount (1: the payload port the camera is
 * on), rid_latitude_deg, rid_longitude_deg, rid_altitude_m (Remote ID; DjiFlightController_Init).
 *
 * Live view is started once (the mount's default source; lenses switch by the camera manager's
 * source selection) and its bytes go to main.c's access-unit splitter and the video socket.
 * Not yet: the zoom read back from the camera (the telemetry reports the last commanded factor),
 * the USB-bulk and network links' HAL (UART only: flight control and telemetry work over it; live
 * view needs one of the others, so on UART alone the video socket stays empty). */
#define _GNU_SOURCE /* cfmakeraw, CRTSCTS, O_CLOEXEC, sem_timedwait under -std=c11 */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <pthread.h>
#include <semaphore.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "dji_camera_manager.h"
#include "dji_core.h"
#include "dji_error.h"
#include "dji_fc_subscription.h"
#include "dji_flight_controller.h"
#include "dji_gimbal_manager.h"
#include "dji_liveview.h"
#include "dji_logger.h"
#include "dji_platform.h"
#include "dji_typedef.h"
#include "dji_version.h"
#include "td_net.h"
#include "td_platform.h"

#define IFNAMSIZ_TD 16 /* Linux's IFNAMSIZ, with its NUL */

#define OK DJI_ERROR_SYSTEM_MODULE_CODE_SUCCESS
#define FAIL DJI_ERROR_SYSTEM_MODULE_CODE_SYSTEM_ERROR

/* ------------------------------------------------------------------ OSAL (POSIX) */
static T_DjiReturnCode task_create(const char *name, void *(*fn)(void *), uint32_t stack, void *arg,
                                   T_DjiTaskHandle *task) {
    (void)name;
    pthread_t *t = malloc(sizeof *t);
    pthread_attr_t attr;
    if (t == NULL) return FAIL;
    pthread_attr_init(&attr);
    if (stack >= PTHREAD_STACK_MIN) pthread_attr_setstacksize(&attr, stack);
    int rc = pthread_create(t, &attr, fn, arg);
    pthread_attr_destroy(&attr);
    if (rc != 0) {
        free(t);
        return FAIL;
    }
    *task = t;
    return OK;
}
static T_DjiReturnCode task_destroy(T_DjiTaskHandle task) {
    pthread_t *t = task;
    if (t == NULL) return FAIL;
    pthread_cancel(*t);
    pthread_join(*t, NULL);
    free(t);
    return OK;
}
static T_DjiReturnCode task_sleep(uint32_t ms) {
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    while (nanosleep(&ts, &ts) < 0 && errno == EINTR) {
    }
    return OK;
}
static T_DjiReturnCode mutex_create(T_DjiMutexHandle *m) {
    pthread_mutex_t *p = malloc(sizeof *p);
    if (p == NULL || pthread_mutex_init(p, NULL) != 0) {
        free(p);
        return FAIL;
    }
    *m = p;
    return OK;
}
static T_DjiReturnCode mutex_destroy(T_DjiMutexHandle m) {
    pthread_mutex_destroy(m);
    free(m);
    return OK;
}
static T_DjiReturnCode mutex_lock(T_DjiMutexHandle m) { return pthread_mutex_lock(m) == 0 ? OK : FAIL; }
static T_DjiReturnCode mutex_unlock(T_DjiMutexHandle m) { return pthread_mutex_unlock(m) == 0 ? OK : FAIL; }
static T_DjiReturnCode sem_create(uint32_t init, T_DjiSemaHandle *s) {
    sem_t *p = malloc(sizeof *p);
    if (p == NULL || sem_init(p, 0, init) != 0) {
        free(p);
        return FAIL;
    }
    *s = p;
    return OK;
}
static T_DjiReturnCode sem_destroy_(T_DjiSemaHandle s) {
    sem_destroy(s);
    free(s);
    return OK;
}
static T_DjiReturnCode sem_wait_(T_DjiSemaHandle s) {
    while (sem_wait(s) < 0)
        if (errno != EINTR) return FAIL;
    return OK;
}
static T_DjiReturnCode sem_timedwait_(T_DjiSemaHandle s, uint32_t ms) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts); /* sem_timedwait's clock */
    ts.tv_sec += ms / 1000;
    ts.tv_nsec += (long)(ms % 1000) * 1000000L;
    if (ts.tv_nsec >= 1000000000L) ts.tv_sec++, ts.tv_nsec -= 1000000000L;
    while (sem_timedwait(s, &ts) < 0)
        if (errno != EINTR) return FAIL;
    return OK;
}
static T_DjiReturnCode sem_post_(T_DjiSemaHandle s) { return sem_post(s) == 0 ? OK : FAIL; }
static T_DjiReturnCode time_ms(uint32_t *ms) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    *ms = (uint32_t)((uint64_t)ts.tv_sec * 1000u + (uint64_t)ts.tv_nsec / 1000000u);
    return OK;
}
static T_DjiReturnCode time_us(uint64_t *us) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    *us = (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
    return OK;
}
static T_DjiReturnCode random_num(uint16_t *r) { return getrandom(r, sizeof *r, 0) == sizeof *r ? OK : FAIL; }
static void *osal_malloc(uint32_t n) { return malloc(n); }
static void osal_free(void *p) { free(p); }

/* ------------------------------------------------------------------ UART (termios) */
static char uart_dev[2][128] = {"/dev/ttyUSB0", "/dev/ttyACM0"};

static speed_t baud_of(uint32_t b) {
    switch (b) {
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 921600: return B921600;
    case 1000000: return B1000000;
    default: return 0;
    }
}
static T_DjiReturnCode uart_init(E_DjiHalUartNum num, uint32_t baud, T_DjiUartHandle *h) {
    const char *dev = uart_dev[num == DJI_HAL_UART_NUM_1 ? 1 : 0];
    speed_t sp = baud_of(baud);
    if (sp == 0) {
        fprintf(stderr, "touchdownd-psdk: UART baud rate %u not supported\n", baud);
        return FAIL;
    }
    int fd = open(dev, O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) {
        fprintf(stderr, "touchdownd-psdk: cannot open the UART %s: %s\n", dev, strerror(errno));
        return FAIL;
    }
    struct termios t;
    if (tcgetattr(fd, &t) < 0) {
        fprintf(stderr, "touchdownd-psdk: %s is not a serial port: %s\n", dev, strerror(errno));
        close(fd);
        return FAIL;
    }
    cfmakeraw(&t);
    cfsetispeed(&t, sp);
    cfsetospeed(&t, sp);
    t.c_cflag |= CLOCAL | CREAD;
    t.c_cflag &= ~(CSTOPB | PARENB | CRTSCTS);
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 1; /* reads return within 0.1 s */
    if (tcsetattr(fd, TCSANOW, &t) < 0) {
        close(fd);
        return FAIL;
    }
    int *p = malloc(sizeof *p);
    if (p == NULL) {
        close(fd);
        return FAIL;
    }
    *p = fd;
    *h = p;
    return OK;
}
static T_DjiReturnCode uart_deinit(T_DjiUartHandle h) {
    close(*(int *)h);
    free(h);
    return OK;
}
static T_DjiReturnCode uart_write(T_DjiUartHandle h, const uint8_t *buf, uint32_t len, uint32_t *real) {
    ssize_t n = write(*(int *)h, buf, len);
    *real = n > 0 ? (uint32_t)n : 0;
    return n < 0 ? FAIL : OK;
}
static T_DjiReturnCode uart_read(T_DjiUartHandle h, uint8_t *buf, uint32_t len, uint32_t *real) {
    ssize_t n = read(*(int *)h, buf, len);
    *real = n > 0 ? (uint32_t)n : 0;
    return n < 0 ? FAIL : OK;
}
static T_DjiReturnCode uart_status(E_DjiHalUartNum num, T_DjiUartStatus *s) {
    s->isConnect = access(uart_dev[num == DJI_HAL_UART_NUM_1 ? 1 : 0], R_OK | W_OK) == 0;
    return OK;
}

/* ------------------------------------------------------------------ network link (td_net.c) */
static char net_if[IFNAMSIZ_TD] = ""; /* app info network_interface: "" = no network link */
static int net_ids[2] = {-1, -1};    /* the adapter's USB IDs from the app info (-1: from sysfs) */

static T_DjiReturnCode net_init(const char *ip, const char *mask, T_DjiNetworkHandle *h) {
    char err[256];
    if (td_net_configure(net_if, ip, mask, err, sizeof err) < 0) {
        fprintf(stderr, "touchdownd-psdk: %s\n", err);
        return FAIL;
    }
    fprintf(stderr, "touchdownd-psdk: network link on %s: %s/%s\n", net_if, ip, mask);
    *h = net_if;
    return OK;
}
static T_DjiReturnCode net_deinit(T_DjiNetworkHandle h) {
    (void)h; /* the address stays: PSDK sets it again at the next start */
    return OK;
}
static T_DjiReturnCode net_device(T_DjiHalNetworkDeviceInfo *d) {
    uint16_t vid, pid;
    char err[256];
    if (net_ids[0] >= 0) {
        d->usbNetAdapter.vid = (uint16_t)net_ids[0], d->usbNetAdapter.pid = (uint16_t)net_ids[1];
        return OK;
    }
    if (td_net_usb_ids("/sys", net_if, &vid, &pid, err, sizeof err) < 0) {
        fprintf(stderr, "touchdownd-psdk: %s\n", err);
        return FAIL;
    }
    d->usbNetAdapter.vid = vid, d->usbNetAdapter.pid = pid;
    return OK;
}

static T_DjiReturnCode console(const uint8_t *data, uint16_t len) {
    fprintf(stderr, "%.*s", (int)len, (const char *)data);
    return OK;
}

/* ------------------------------------------------------------------ the app-info file */
typedef struct {
    char app_name[32], app_id[17], app_key[33], app_license[513], account[64], baud[8];
    int mount;
    int net_vid, net_pid; /* the network link's USB adapter (-1: from sysfs) */
    double rid_lat, rid_lon, rid_alt;
} app_info;

static int set_field(char *dst, size_t cap, const char *key, const char *v, char *err, size_t errlen) {
    if (strlen(v) >= cap) {
        snprintf(err, errlen, "app info: %s is %zu characters (at most %zu)", key, strlen(v), cap - 1);
        return -1;
    }
    strcpy(dst, v);
    return 0;
}

static int hex16(int *dst, const char *key, const char *v, char *err, size_t errlen) {
    char *end = NULL;
    long x = strtol(v, &end, 16);
    if (end == v || *end != '\0' || x < 0 || x > 0xffff) {
        snprintf(err, errlen, "app info: %s = '%s': expected a USB ID, 4 hex digits (e.g. 0b95)", key, v);
        return -1;
    }
    *dst = (int)x;
    return 0;
}

static int read_app_info(const char *path, app_info *a, char *err, size_t errlen) {
    memset(a, 0, sizeof *a);
    strcpy(a->baud, "460800");
    a->mount = 1;
    a->net_vid = a->net_pid = -1;
    if (path == NULL) {
        snprintf(err, errlen, "no app-info file: pass --platform-option /path/to/app-info (see the README)");
        return -1;
    }
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        snprintf(err, errlen, "app info %s: %s", path, strerror(errno));
        return -1;
    }
    char line[700];
    int n = 0, rc = 0;
    while (rc == 0 && fgets(line, sizeof line, f)) {
        n++;
        char *s = line, *eq, *end;
        while (*s == ' ' || *s == '\t') s++;
        if (*s == '#' || *s == '\n' || *s == '\0') continue;
        eq = strchr(s, '=');
        if (eq == NULL) {
            snprintf(err, errlen, "app info %s line %d: expected key = value", path, n);
            rc = -1;
            break;
        }
        *eq = '\0';
        char *v = eq + 1;
        for (end = eq - 1; end >= s && (*end == ' ' || *end == '\t'); end--) *end = '\0';
        while (*v == ' ' || *v == '\t') v++;
        for (end = v + strlen(v) - 1; end >= v && (*end == '\n' || *end == '\r' || *end == ' '); end--) *end = '\0';
        if (strcmp(s, "app_name") == 0) rc = set_field(a->app_name, sizeof a->app_name, s, v, err, errlen);
        else if (strcmp(s, "app_id") == 0) rc = set_field(a->app_id, sizeof a->app_id, s, v, err, errlen);
        else if (strcmp(s, "app_key") == 0) rc = set_field(a->app_key, sizeof a->app_key, s, v, err, errlen);
        else if (strcmp(s, "app_license") == 0) rc = set_field(a->app_license, sizeof a->app_license, s, v, err, errlen);
        else if (strcmp(s, "developer_account") == 0) rc = set_field(a->account, sizeof a->account, s, v, err, errlen);
        else if (strcmp(s, "baud_rate") == 0) rc = set_field(a->baud, sizeof a->baud, s, v, err, errlen);
        else if (strcmp(s, "uart0") == 0) rc = set_field(uart_dev[0], sizeof uart_dev[0], s, v, err, errlen);
        else if (strcmp(s, "uart1") == 0) rc = set_field(uart_dev[1], sizeof uart_dev[1], s, v, err, errlen);
        else if (strcmp(s, "mount") == 0) a->mount = atoi(v);
        else if (strcmp(s, "network_interface") == 0) rc = set_field(net_if, sizeof net_if, s, v, err, errlen);
        else if (strcmp(s, "network_usb_vid") == 0) rc = hex16(&a->net_vid, s, v, err, errlen);
        else if (strcmp(s, "network_usb_pid") == 0) rc = hex16(&a->net_pid, s, v, err, errlen);
        else if (strcmp(s, "rid_latitude_deg") == 0) a->rid_lat = atof(v);
        else if (strcmp(s, "rid_longitude_deg") == 0) a->rid_lon = atof(v);
        else if (strcmp(s, "rid_altitude_m") == 0) a->rid_alt = atof(v);
        else {
            snprintf(err, errlen, "app info %s line %d: unknown key '%s'", path, n, s);
            rc = -1;
        }
    }
    fclose(f);
    if (rc == 0) {
        const char *missing = !a->app_name[0] ? "app_name" : !a->app_id[0] ? "app_id" : !a->app_key[0] ? "app_key"
                              : !a->app_license[0] ? "app_license" : !a->account[0] ? "developer_account" : NULL;
        if (missing) {
            snprintf(err, errlen, "app info %s: %s is missing", path, missing);
            rc = -1;
        } else if ((a->net_vid < 0) != (a->net_pid < 0)) {
            snprintf(err, errlen, "app info %s: network_usb_vid and network_usb_pid: both or neither", path);
            rc = -1;
        } else if (a->mount < 1 || a->mount > 3) {
            snprintf(err, errlen, "app info %s: mount %d: expected 1, 2 or 3 (the payload port)", path, a->mount);
            rc = -1;
        }
    }
    return rc;
}

/* ------------------------------------------------------------------ the ops */
static E_DjiMountPosition mount = DJI_MOUNT_POSITION_PAYLOAD_PORT_NO1;
static float zoom_now = 1.0f;

static int obtain(void *c) {
    (void)c;
    return (int)DjiFlightController_ObtainJoystickCtrlAuthority();
}
static int release(void *c) {
    (void)c;
    return (int)DjiFlightController_ReleaseJoystickCtrlAuthority();
}
static int set_mode(void *c) {
    (void)c;
    T_DjiFlightControllerJoystickMode m = {
        DJI_FLIGHT_CONTROLLER_HORIZONTAL_VELOCITY_CONTROL_MODE, DJI_FLIGHT_CONTROLLER_VERTICAL_VELOCITY_CONTROL_MODE,
        DJI_FLIGHT_CONTROLLER_YAW_ANGLE_RATE_CONTROL_MODE, DJI_FLIGHT_CONTROLLER_HORIZONTAL_BODY_COORDINATE,
        DJI_FLIGHT_CONTROLLER_STABLE_CONTROL_MODE_ENABLE};
    DjiFlightController_SetJoystickMode(m);
    return 0;
}
static int joystick(void *c, float f, float r, float u, float y) {
    (void)c;
    T_DjiFlightControllerJoystickCommand cmd = {f, r, u, y}; /* body FRU: x forward, y right, z up */
    return (int)DjiFlightController_ExecuteJoystickAction(cmd);
}
static int land(void *c) {
    (void)c;
    return (int)DjiFlightController_StartLanding();
}
static int confirm_land(void *c) {
    (void)c;
    return (int)DjiFlightController_StartConfirmLanding();
}
static int cancel_land(void *c) {
    (void)c;
    return (int)DjiFlightController_CancelLanding();
}
static int gimbal_angle(void *c, float pitch, float yaw) {
    (void)c;
    T_DjiGimbalManagerRotation r = {DJI_GIMBAL_ROTATION_MODE_ABSOLUTE_ANGLE, pitch, 0.0f, yaw, 0.5};
    return (int)DjiGimbalManager_Rotate(mount, r);
}
static int gimbal_rate(void *c, float pitch, float yaw) {
    (void)c;
    T_DjiGimbalManagerRotation r = {DJI_GIMBAL_ROTATION_MODE_SPEED, pitch, 0.0f, yaw, 0.1};
    return (int)DjiGimbalManager_Rotate(mount, r);
}
static int zoom(void *c, float factor) {
    (void)c;
    E_DjiCameraZoomDirection d = factor >= zoom_now ? DJI_CAMERA_ZOOM_DIRECTION_IN : DJI_CAMERA_ZOOM_DIRECTION_OUT;
    int rc = (int)DjiCameraManager_SetOpticalZoomParam(mount, d, factor);
    if (rc == 0) zoom_now = factor;
    return rc;
}
static int source(void *c, td_lens lens) {
    (void)c;
    E_DjiCameraManagerStreamSource s = lens == TD_LENS_ZOOM ? DJI_CAMERA_MANAGER_SOURCE_ZOOM_CAM
                                       : lens == TD_LENS_IR ? DJI_CAMERA_MANAGER_SOURCE_IR_CAM
                                                            : DJI_CAMERA_MANAGER_SOURCE_WIDE_CAM;
    return (int)DjiCameraManager_SetStreamSource(mount, s);
}

/* ------------------------------------------------------------------ start-up */
static td_bridge *bridge = NULL;
static pthread_mutex_t *bridge_lock = NULL;

static const char *holder_name(E_DjiFlightControllerJoystickCtrlAuthority a) {
    switch (a) {
    case DJI_FLIGHT_CONTROLLER_JOYSTICK_CTRL_AUTHORITY_RC: return "rc";
    case DJI_FLIGHT_CONTROLLER_JOYSTICK_CTRL_AUTHORITY_MSDK: return "msdk";
    case DJI_FLIGHT_CONTROLLER_JOYSTICK_CTRL_AUTHORITY_INTERNAL: return "internal";
    case DJI_FLIGHT_CONTROLLER_JOYSTICK_CTRL_AUTHORITY_OSDK: return "psdk";
    default: return "unknown";
    }
}

static T_DjiReturnCode on_authority(T_DjiFlightControllerJoystickCtrlAuthorityEventInfo e) {
    if (bridge == NULL || bridge_lock == NULL) return OK;
    char why[48];
    snprintf(why, sizeof why, "authority switch event %d", (int)e.joystickCtrlAuthoritySwitchEvent);
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    pthread_mutex_lock(bridge_lock);
    td_bridge_authority(bridge, holder_name(e.curJoystickCtrlAuthority), why,
                        (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000);
    pthread_mutex_unlock(bridge_lock);
    return OK;
}

static void on_liveview(E_DjiLiveViewCameraPosition position, const uint8_t *buf, uint32_t len) {
    (void)position;
    td_main_video_bytes(buf, len); /* cut into access units for the video socket (main.c) */
}

static int step(const char *what, T_DjiReturnCode rc, char *err, size_t errlen) {
    if (rc == OK) return 0;
    snprintf(err, errlen, "%s failed (PSDK 0x%08llx)", what, (unsigned long long)rc);
    return -1;
}

typedef struct {
    E_DjiFcSubscriptionTopic topic;
    E_DjiDataSubscriptionTopicFreq hz;
    const char *name;
} topic_sub;

/* three frequency classes (PSDK allows four), each far under its 242-byte budget */
static const topic_sub TOPICS[] = {
    {DJI_FC_SUBSCRIPTION_TOPIC_QUATERNION, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "quaternion"},
    {DJI_FC_SUBSCRIPTION_TOPIC_VELOCITY, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "velocity"},
    {DJI_FC_SUBSCRIPTION_TOPIC_GIMBAL_ANGLES, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "gimbal angles"},
    {DJI_FC_SUBSCRIPTION_TOPIC_RC_WITH_FLAG_DATA, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "RC"},
    {DJI_FC_SUBSCRIPTION_TOPIC_STATUS_FLIGHT, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "flight status"},
    {DJI_FC_SUBSCRIPTION_TOPIC_STATUS_DISPLAYMODE, DJI_DATA_SUBSCRIPTION_TOPIC_50_HZ, "display mode"},
    {DJI_FC_SUBSCRIPTION_TOPIC_HEIGHT_FUSION, DJI_DATA_SUBSCRIPTION_TOPIC_10_HZ, "height fusion"},
    {DJI_FC_SUBSCRIPTION_TOPIC_ALTITUDE_FUSED, DJI_DATA_SUBSCRIPTION_TOPIC_10_HZ, "fused altitude"},
    {DJI_FC_SUBSCRIPTION_TOPIC_CONTROL_DEVICE, DJI_DATA_SUBSCRIPTION_TOPIC_10_HZ, "control device"},
    {DJI_FC_SUBSCRIPTION_TOPIC_ALTITUDE_OF_HOMEPOINT, DJI_DATA_SUBSCRIPTION_TOPIC_1_HZ, "home altitude"},
    {DJI_FC_SUBSCRIPTION_TOPIC_BATTERY_INFO, DJI_DATA_SUBSCRIPTION_TOPIC_1_HZ, "battery"},
};

int td_platform_start(const char *option, td_platform_info *info, char *err, size_t errlen) {
    static const T_DjiOsalHandler osal = {task_create, task_destroy, task_sleep,    mutex_create, mutex_destroy,
                                          mutex_lock,  mutex_unlock, sem_create,    sem_destroy_, sem_wait_,
                                          sem_timedwait_, sem_post_, time_ms, time_us, random_num, osal_malloc,
                                          osal_free};
    static const T_DjiHalUartHandler uart = {uart_init, uart_deinit, uart_write, uart_read, uart_status, NULL};
    static T_DjiLoggerConsole cons = {console, DJI_LOGGER_CONSOLE_LOG_LEVEL_WARN, false};
    app_info a;
    if (read_app_info(option, &a, err, errlen) < 0) return -1;
    mount = (E_DjiMountPosition)a.mount;
    if (step("DjiPlatform_RegOsalHandler", DjiPlatform_RegOsalHandler(&osal), err, errlen) < 0) return -1;
    if (step("DjiPlatform_RegHalUartHandler", DjiPlatform_RegHalUartHandler(&uart), err, errlen) < 0) return -1;
    if (net_if[0] != '\0') { /* the high-speed link for live view: network (USB bulk is not written yet) */
        static T_DjiHalNetworkHandler net = {net_init, net_deinit, net_device};
        net_ids[0] = a.net_vid, net_ids[1] = a.net_pid;
        if (step("DjiPlatform_RegHalNetworkHandler", DjiPlatform_RegHalNetworkHandler(&net), err, errlen) < 0)
            return -1;
    }
    if (step("DjiLogger_AddConsole", DjiLogger_AddConsole(&cons), err, errlen) < 0) return -1;
    T_DjiUserInfo u;
    memset(&u, 0, sizeof u);
    /* the fixed-size fields need no terminator when full (PSDK reads them by length) */
    memcpy(u.appName, a.app_name, strlen(a.app_name)); /* lengths checked against the fields' sizes */
    memcpy(u.appId, a.app_id, strlen(a.app_id) < sizeof u.appId ? strlen(a.app_id) : sizeof u.appId);
    memcpy(u.appKey, a.app_key, strlen(a.app_key) < sizeof u.appKey ? strlen(a.app_key) : sizeof u.appKey);
    memcpy(u.appLicense, a.app_license,
           strlen(a.app_license) < sizeof u.appLicense ? strlen(a.app_license) : sizeof u.appLicense);
    memcpy(u.developerAccount, a.account, strlen(a.account));
    memcpy(u.baudRate, a.baud, strlen(a.baud) < sizeof u.baudRate ? strlen(a.baud) : sizeof u.baudRate);
    if (step("DjiCore_Init (is the aircraft on, the E-Port cabled and the app info right?)", DjiCore_Init(&u), err,
             errlen) < 0)
        return -1;
    DjiCore_SetAlias("touchdownd");
    if (step("DjiFcSubscription_Init", DjiFcSubscription_Init(), err, errlen) < 0) return -1;
    for (size_t i = 0; i < sizeof TOPICS / sizeof *TOPICS; i++) {
        char what[64];
        snprintf(what, sizeof what, "subscribing to %s", TOPICS[i].name);
        if (step(what, DjiFcSubscription_SubscribeTopic(TOPICS[i].topic, TOPICS[i].hz, NULL), err, errlen) < 0)
            return -1;
    }
#if DJI_VERSION_MAJOR > 3 || (DJI_VERSION_MAJOR == 3 && DJI_VERSION_MINOR >= 6)
    T_DjiFlightControllerRidInfo rid = {a.rid_lat, a.rid_lon, (uint16_t)a.rid_alt};
    if (step("DjiFlightController_Init", DjiFlightController_Init(rid), err, errlen) < 0) return -1;
#else
    if (step("DjiFlightController_Init", DjiFlightController_Init(), err, errlen) < 0) return -1;
#endif
    if (step("DjiFlightController_RegJoystickCtrlAuthorityEventCallback",
             DjiFlightController_RegJoystickCtrlAuthorityEventCallback(on_authority), err, errlen) < 0)
        return -1;
    if (step("DjiGimbalManager_Init", DjiGimbalManager_Init(), err, errlen) < 0) return -1;
    /* yaw-follow: the gimbal's yaw turns with the aircraft and its absolute yaw is the body's, as the
     * daemon counts its pan (DJI's OSDK documents this for the follow mode; not tried on hardware) */
    if (step("DjiGimbalManager_SetMode", DjiGimbalManager_SetMode(mount, DJI_GIMBAL_MODE_YAW_FOLLOW), err, errlen) < 0)
        return -1;
    if (step("DjiCameraManager_Init", DjiCameraManager_Init(), err, errlen) < 0) return -1;
    /* live view, started once: the camera manager's source selection switches lenses (never a
     * restart). Over a UART-only link there is none: flight control works without it. */
    T_DjiReturnCode lv = DjiLiveview_Init();
    if (lv == OK) lv = DjiLiveview_StartH264Stream((E_DjiLiveViewCameraPosition)mount, DJI_LIVEVIEW_CAMERA_SOURCE_DEFAULT,
                                                   on_liveview);
    if (lv != OK)
        fprintf(stderr, "touchdownd-psdk: no live view (PSDK 0x%08llx; it needs the USB-bulk or network link): "
                        "the video socket stays empty\n", (unsigned long long)lv);
    if (step("DjiCore_ApplicationStart", DjiCore_ApplicationStart(), err, errlen) < 0) return -1;
    td_psdk_ops ops = {obtain,      release,      set_mode,    joystick, land,   confirm_land,
                       cancel_land, gimbal_angle, gimbal_rate, zoom,     source, NULL};
    info->ops = ops;
    snprintf(info->psdk_version, sizeof info->psdk_version, "%d.%d.%d", DJI_VERSION_MAJOR, DJI_VERSION_MINOR,
             DJI_VERSION_MODIFY);
    snprintf(info->aircraft, sizeof info->aircraft, "DJI");
    snprintf(info->camera, sizeof info->camera, "mount %d", a.mount);
    return 0;
}

void td_platform_attach(td_bridge *b, pthread_mutex_t *lock) {
    bridge = b;
    bridge_lock = lock;
}

static uint32_t last_q_ms = 0;

int td_platform_tick(td_bridge *b, int64_t now_ms) {
    td_telemetry *t = &b->tel;
    T_DjiDataTimestamp ts;
    T_DjiFcSubscriptionQuaternion q;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_QUATERNION, (uint8_t *)&q, sizeof q, &ts) !=
        OK)
        return 0;
    if (ts.millisecond == last_q_ms) return 0; /* the same sample again: nothing new to send */
    last_q_ms = ts.millisecond;
    t->q[0] = q.q0, t->q[1] = q.q1, t->q[2] = q.q2, t->q[3] = q.q3, t->has_q = 1;
    T_DjiFcSubscriptionVelocity v;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_VELOCITY, (uint8_t *)&v, sizeof v, NULL) ==
        OK) {
        t->vel_neu[0] = v.data.x, t->vel_neu[1] = v.data.y, t->vel_neu[2] = v.data.z;
        t->vel_healthy = v.health == DJI_FC_SUBSCRIPTION_DATA_HEALTH;
        t->has_vel = 1;
    }
    T_DjiFcSubscriptionGimbalAngles g;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_GIMBAL_ANGLES, (uint8_t *)&g, sizeof g,
                                                NULL) == OK) {
        t->gimbal_deg[0] = g.x, t->gimbal_deg[1] = g.y, t->gimbal_deg[2] = g.z, t->has_gimbal = 1;
    }
    T_DjiFcSubscriptionFlightStatus fs;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_STATUS_FLIGHT, (uint8_t *)&fs, sizeof fs,
                                                NULL) == OK) {
        snprintf(t->flight_status, sizeof t->flight_status, "%s",
                 fs == DJI_FC_SUBSCRIPTION_FLIGHT_STATUS_IN_AIR     ? "in_air"
                 : fs == DJI_FC_SUBSCRIPTION_FLIGHT_STATUS_ON_GROUND ? "on_ground"
                                                                     : "stopped");
        t->has_status = 1;
    }
    T_DjiFcSubscriptionDisplaymode dm;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_STATUS_DISPLAYMODE, (uint8_t *)&dm,
                                                sizeof dm, NULL) == OK)
        t->display_mode = dm, t->has_display = 1;
    T_DjiFcSubscriptionHeightFusion hf;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_HEIGHT_FUSION, (uint8_t *)&hf, sizeof hf,
                                                NULL) == OK)
        t->height_agl_m = hf, t->has_height = 1;
    T_DjiFcSubscriptionAltitudeFused af;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_ALTITUDE_FUSED, (uint8_t *)&af, sizeof af,
                                                NULL) == OK)
        t->altitude_m = af, t->has_altitude = 1;
    T_DjiFcSubscriptionAltitudeOfHomePoint ah;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_ALTITUDE_OF_HOMEPOINT, (uint8_t *)&ah,
                                                sizeof ah, NULL) == OK)
        t->home_altitude_m = ah, t->has_home = 1;
    T_DjiFcSubscriptionWholeBatteryInfo bat;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_BATTERY_INFO, (uint8_t *)&bat, sizeof bat,
                                                NULL) == OK)
        t->battery_pct = bat.percentage, t->has_battery = 1;
    T_DjiFcSubscriptionControlDevice cd;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_CONTROL_DEVICE, (uint8_t *)&cd, sizeof cd,
                                                NULL) == OK) {
        /* the M300/M350 layout (deviceStatus: 0 rc, 1 app, 4 psdk) */
        const char *who = cd.deviceStatus == 4 ? "psdk" : cd.deviceStatus == 1 ? "msdk" : cd.deviceStatus == 0 ? "rc"
                                                                                                               : "unknown";
        td_bridge_authority(b, who, "control-device topic", now_ms);
    }
    T_DjiFcSubscriptionRCWithFlagData rc;
    if (DjiFcSubscription_GetLatestValueOfTopic(DJI_FC_SUBSCRIPTION_TOPIC_RC_WITH_FLAG_DATA, (uint8_t *)&rc, sizeof rc,
                                                NULL) == OK) {
        const float sticks[4] = {rc.roll, rc.pitch, rc.yaw, rc.throttle};
        t->rc_connected = rc.flag.logicConnected;
        td_bridge_rc(b, sticks, now_ms);
    }
    t->zoom = zoom_now, t->has_zoom = 1;
    return 1;
}

int td_platform_fd(void) { return -1; }
void td_platform_readable(td_bridge *b, int64_t now_ms) {
    (void)b;
    (void)now_ms;
}
void td_platform_stop(void) {
    if (bridge != NULL && bridge->state == TD_ACTIVE) DjiFlightController_ReleaseJoystickCtrlAuthority();
}
