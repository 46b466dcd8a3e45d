/* The network link's host side (PSDK's network HAL, td_psdk.c): PSDK names the address and netmask
 * the computer's end of the link must have, and asks which USB network adapter carries it.
 * Plain Linux (ioctl, sysfs), no PSDK: tested in the stubbed build. SPDX-License-Identifier: MIT */
#ifndef TD_NET_H
#define TD_NET_H

#include <stddef.h>
#include <stdint.h>

/* Bring the interface `ifname` up with the IPv4 address `ip` and netmask `mask` (dotted quads).
 * Needs CAP_NET_ADMIN (the systemd unit grants it). 0, or -1 with why in err. */
int td_net_configure(const char *ifname, const char *ip, const char *mask, char *err, size_t errlen);

/* The USB vendor and product IDs of the adapter behind `ifname`, from sysfs under `sysfs` ("/sys"
 * on a real system): <sysfs>/class/net/<ifname>/device/../id{Vendor,Product}. 0, or -1 with why
 * (no such interface; not a USB device: set network_usb_vid / network_usb_pid in the app info). */
int td_net_usb_ids(const char *sysfs, const char *ifname, uint16_t *vid, uint16_t *pid, char *err, size_t errlen);

#endif
