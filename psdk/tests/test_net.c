/* td_net: the USB IDs from a fake sysfs tree; the interface configured in a private network
 * namespace (run as `unshare -rn build/test_net --configure`: it sets the namespace's own loopback,
 * nothing of the machine's). SPDX-License-Identifier: MIT */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <ifaddrs.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "../src/td_net.h"

#define CHECK(c)                                                                   \
    do {                                                                           \
        if (!(c)) {                                                                \
            fprintf(stderr, "test_net: %s:%d: check failed: %s\n", __FILE__, __LINE__, #c); \
            exit(1);                                                               \
        }                                                                          \
    } while (0)

static void put(const char *path, const char *text) {
    FILE *f = fopen(path, "w");
    CHECK(f != NULL);
    fputs(text, f);
    fclose(f);
}

static void test_usb_ids(void) {
    char root[] = "/tmp/td-net-XXXXXX", p[600], err[256];
    CHECK(mkdtemp(root) != NULL);
    /* <root>/class/net/eth1/device -> <root>/devices/usb1/1-1/1-1:1.0; the IDs are on 1-1 */
    snprintf(p, sizeof p, "mkdir -p %s/class/net/eth1 %s/class/net/wlan0 %s/devices/usb1/1-1/1-1:1.0", root, root,
             root);
    CHECK(system(p) == 0);
    snprintf(p, sizeof p, "%s/devices/usb1/1-1/idVendor", root);
    put(p, "0b95\n");
    snprintf(p, sizeof p, "%s/devices/usb1/1-1/idProduct", root);
    put(p, "1790\n");
    char target[600];
    snprintf(target, sizeof target, "%s/devices/usb1/1-1/1-1:1.0", root);
    snprintf(p, sizeof p, "%s/class/net/eth1/device", root);
    CHECK(symlink(target, p) == 0);
    uint16_t vid = 0, pid = 0;
    CHECK(td_net_usb_ids(root, "eth1", &vid, &pid, err, sizeof err) == 0);
    CHECK(vid == 0x0b95 && pid == 0x1790);
    CHECK(td_net_usb_ids(root, "wlan0", &vid, &pid, err, sizeof err) < 0); /* no USB device behind it */
    CHECK(strstr(err, "network_usb_vid") != NULL);
    CHECK(td_net_usb_ids(root, "eth9", &vid, &pid, err, sizeof err) < 0);
    CHECK(strstr(err, "no interface eth9") != NULL);
    snprintf(p, sizeof p, "rm -rf %s", root);
    CHECK(system(p) == 0);
    printf("td_net usb ids: the adapter's IDs from sysfs; a non-USB or missing interface named\n");
}

static void test_configure(void) {
    char err[256];
    CHECK(td_net_configure("lo", "192.168.140.2", "255.255.255.0", err, sizeof err) == 0);
    struct ifaddrs *ifa, *i;
    int found = 0;
    CHECK(getifaddrs(&ifa) == 0);
    for (i = ifa; i != NULL; i = i->ifa_next) {
        if (i->ifa_addr == NULL || i->ifa_addr->sa_family != AF_INET || strcmp(i->ifa_name, "lo") != 0) continue;
        char a[INET_ADDRSTRLEN], m[INET_ADDRSTRLEN];
        inet_ntop(AF_INET, &((struct sockaddr_in *)i->ifa_addr)->sin_addr, a, sizeof a);
        inet_ntop(AF_INET, &((struct sockaddr_in *)i->ifa_netmask)->sin_addr, m, sizeof m);
        found |= strcmp(a, "192.168.140.2") == 0 && strcmp(m, "255.255.255.0") == 0;
    }
    freeifaddrs(ifa);
    CHECK(found);
    CHECK(td_net_configure("lo", "192.168.140.300", "255.255.255.0", err, sizeof err) < 0);
    CHECK(strstr(err, "not an IPv4 address") != NULL);
    CHECK(td_net_configure("nonesuch0", "192.168.140.2", "255.255.255.0", err, sizeof err) < 0);
    CHECK(strstr(err, "nonesuch0") != NULL);
    CHECK(td_net_configure("", "1.2.3.4", "255.0.0.0", err, sizeof err) < 0);
    printf("td_net configure: up, address and netmask set (read back); bad address, interface named\n");
}

int main(int argc, char **argv) {
    if (argc > 1 && strcmp(argv[1], "--configure") == 0)
        test_configure();
    else
        test_usb_ids();
    return 0;
}
