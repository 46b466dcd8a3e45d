/* The network link's host side (td_net.h). SPDX-License-Identifier: MIT */
#define _GNU_SOURCE
#include "td_net.h"

#include <arpa/inet.h>
#include <errno.h>
#include <net/if.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

static int set_addr(int fd, const char *ifname, unsigned long req, const char *what, const char *dotted, char *err,
                    size_t errlen) {
    struct ifreq ifr;
    struct sockaddr_in sin;
    memset(&ifr, 0, sizeof ifr);
    memset(&sin, 0, sizeof sin);
    sin.sin_family = AF_INET;
    if (inet_pton(AF_INET, dotted, &sin.sin_addr) != 1) {
        snprintf(err, errlen, "network link: %s '%s' is not an IPv4 address", what, dotted);
        return -1;
    }
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", ifname);
    memcpy(&ifr.ifr_addr, &sin, sizeof sin);
    if (ioctl(fd, req, &ifr) < 0) {
        snprintf(err, errlen, "network link: setting the %s of %s to %s: %s%s", what, ifname, dotted, strerror(errno),
                 errno == EPERM ? " (needs CAP_NET_ADMIN: see the README)" : "");
        return -1;
    }
    return 0;
}

int td_net_configure(const char *ifname, const char *ip, const char *mask, char *err, size_t errlen) {
    if (ifname == NULL || ifname[0] == '\0' || strlen(ifname) >= IFNAMSIZ) {
        snprintf(err, errlen, "network link: no interface name (network_interface in the app info)");
        return -1;
    }
    if (ip == NULL || mask == NULL) {
        snprintf(err, errlen, "network link: PSDK gave no address or netmask");
        return -1;
    }
    int fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd < 0) {
        snprintf(err, errlen, "network link: socket: %s", strerror(errno));
        return -1;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", ifname);
    int rc = -1;
    if (ioctl(fd, SIOCGIFFLAGS, &ifr) < 0) {
        snprintf(err, errlen, "network link: interface %s: %s", ifname, strerror(errno));
    } else {
        ifr.ifr_flags |= IFF_UP;
        if (ioctl(fd, SIOCSIFFLAGS, &ifr) < 0)
            snprintf(err, errlen, "network link: bringing %s up: %s%s", ifname, strerror(errno),
                     errno == EPERM ? " (needs CAP_NET_ADMIN: see the README)" : "");
        else if (set_addr(fd, ifname, SIOCSIFADDR, "address", ip, err, errlen) == 0 &&
                 set_addr(fd, ifname, SIOCSIFNETMASK, "netmask", mask, err, errlen) == 0)
            rc = 0;
    }
    close(fd);
    return rc;
}

static int read_hex(const char *path, uint16_t *out) {
    FILE *f = fopen(path, "r");
    if (f == NULL) return -1;
    char buf[16] = {0};
    char *end = NULL;
    int ok = fgets(buf, sizeof buf, f) != NULL;
    fclose(f);
    if (!ok) return -1;
    unsigned long v = strtoul(buf, &end, 16);
    if (end == buf || v > 0xffff || (*end != '\n' && *end != '\0')) return -1;
    *out = (uint16_t)v;
    return 0;
}

int td_net_usb_ids(const char *sysfs, const char *ifname, uint16_t *vid, uint16_t *pid, char *err, size_t errlen) {
    char dir[512], path[600];
    snprintf(dir, sizeof dir, "%s/class/net/%s", sysfs, ifname);
    if (access(dir, F_OK) != 0) {
        snprintf(err, errlen, "network link: no interface %s (%s)", ifname, dir);
        return -1;
    }
    snprintf(path, sizeof path, "%s/device/../idVendor", dir);
    int a = read_hex(path, vid);
    snprintf(path, sizeof path, "%s/device/../idProduct", dir);
    int b = read_hex(path, pid);
    if (a < 0 || b < 0) {
        snprintf(err, errlen,
                 "network link: %s is not a USB adapter sysfs knows the IDs of: set network_usb_vid and "
                 "network_usb_pid in the app info",
                 ifname);
        return -1;
    }
    return 0;
}
